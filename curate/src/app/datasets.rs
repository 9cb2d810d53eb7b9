//! `curate datasets`: what an input folder holds, adapter by adapter, and why.

use std::collections::BTreeMap;

use super::{AppError, out, print_json};
use crate::args::DatasetsRequest;

/// Lists what each adapter found; exit 1 when names collide (`run` refuses such an input).
pub(super) fn datasets(req: &DatasetsRequest) -> Result<u8, AppError> {
    let (input, dataset, json) = (&req.input, req.dataset.as_deref(), req.json);
    let disc = crate::datasets::discover_listing(input, dataset)?;
    // Colliding names are listed (the listing is what finds them), and the exit says that
    // `run` refuses this input as it is.
    let code = if disc.collisions.is_empty() { 0 } else { 1 };
    if json {
        print_json(&disc)?;
        return Ok(code);
    }
    let mut lines: Vec<String> = Vec::new();
    lines.push(format!("{}:", input.display()));
    for f in &disc.found {
        lines.push(format!(
            "  {:<13} {:>6} panorama(s) in {:>4} scene(s), {:>6} with ground truth",
            f.dataset, f.images, f.scenes, f.with_gt
        ));
        lines.push(format!("                because: {}", f.signature));
    }
    let mut per_scene: BTreeMap<(String, String), usize> = BTreeMap::new();
    for r in &disc.records {
        *per_scene.entry((r.dataset.clone(), r.scene_id.clone())).or_default() += 1;
    }
    for ((d, s), n) in per_scene.iter().take(20) {
        lines.push(format!("    {d}/{s}: {n}"));
    }
    if per_scene.len() > 20 {
        lines.push(format!("    … and {} more scenes", per_scene.len() - 20));
    }
    if !disc.skipped.is_empty() {
        lines.push(format!("  skipped {} file(s):", disc.skipped.len()));
        for s in disc.skipped.iter().take(20) {
            lines.push(format!("    {}: {}", s.path.display(), s.reason));
        }
        if disc.skipped.len() > 20 {
            lines.push(format!("    … and {} more", disc.skipped.len() - 20));
        }
    }
    if !disc.collisions.is_empty() {
        lines.push(format!(
            "  {} item name(s) taken by more than one input (`curate run` refuses them; rename all but one of each):",
            disc.collisions.len()
        ));
        for c in &disc.collisions {
            let files: Vec<String> = c.files.iter().map(|f| f.display().to_string()).collect();
            lines.push(format!("    {}: {}", c.key, files.join(", ")));
        }
    }
    for l in lines {
        if !out(format_args!("{l}")) {
            break;
        }
    }
    Ok(code)
}
