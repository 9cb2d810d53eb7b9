//! `curate review apply` and `curate review import`: a curator's decisions, or masks
//! corrected in an annotation tool, recorded as overrides of a work directory.

use super::{AppError, print_json};
use crate::args::{ImportFormat, ReviewApplyRequest, ReviewImportRequest};
use crate::workdir::WorkDir;

/// Records a decisions file and says what it changed.
pub(super) fn apply(req: &ReviewApplyRequest) -> Result<u8, AppError> {
    let to = &req.to;
    let a =
        crate::review::apply(&req.file, &to.out, &to.config, to.who.as_deref(), to.why.as_deref())?;
    let actions: Vec<String> = a.by_action.iter().map(|(k, v)| format!("{v} {k}")).collect();
    crate::say!(
        "recorded {} decision(s) ({}) in {}; {} panorama(s) changed: `curate run` re-exports them",
        a.decisions,
        actions.join(", "),
        to.out.join("overrides.jsonl").display(),
        a.items
    );
    Ok(0)
}

/// Turns an annotation tool's masks into pixel overrides and says what changed.
pub(super) fn import(req: &ReviewImportRequest) -> Result<u8, AppError> {
    let (to, dir) = (&req.to, &req.dir);
    let work = WorkDir::new(&to.out);
    let note = std::path::absolute(dir).unwrap_or_else(|_| dir.clone());
    let note = note.display().to_string();
    let by = crate::pack::import::ImportBy {
        source: Some(&note),
        who: to.who.as_deref(),
        why: to.why.as_deref(),
    };
    let r = match req.format {
        ImportFormat::LabelStudio => crate::pack::labelstudio::import(&work, &to.config, dir, &by)?,
        ImportFormat::Voc => crate::pack::voc::import(&work, &to.config, dir, &by)?,
    };
    if req.json {
        print_json(&r)?;
    } else if req.format == ImportFormat::LabelStudio {
        crate::say!(
            "read {} annotated task(s) from {} ({} without annotation left alone): {} pixel(s) differ from curate's labels; {} panorama(s) changed: `curate run` re-exports them",
            r.files,
            dir.display(),
            r.unannotated.unwrap_or(0),
            r.pixels,
            r.items_changed
        );
    } else {
        crate::say!(
            "read {} mask(s) from {}: {} pixel(s) differ from curate's labels; {} panorama(s) changed: `curate run` re-exports them",
            r.files,
            dir.join("SegmentationClass").display(),
            r.pixels,
            r.items_changed
        );
    }
    if !r.unmatched.is_empty() {
        crate::say!(
            "{} file(s) name no item of {} and were left alone, e.g. {}",
            r.unmatched.len(),
            to.out.display(),
            r.unmatched[0]
        );
    }
    Ok(0)
}
