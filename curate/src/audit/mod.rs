//! `curate audit`: a static report of a work directory, opened from disk with no server —
//! the index (run summary, per-class table, with ground truth the confusion of the labels
//! and the masks the verifier got wrong), paginated lists of removed, unjudged, kept
//! (sampled) and unlabelled masks, per class too, and a page per panorama with its label
//! maps and mask outlines. Each mask row takes a decision (remove, restore, relabel) that
//! the browser keeps and saves as a file for `curate review apply`.

pub mod assets;
pub mod collect;
mod item;
pub mod render;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub use collect::{GtOptions, MaskRow, Report};

use crate::config::Config;
use crate::store::{StoreError, write_atomic};
use crate::workdir::WorkDir;

/// Why the report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum AuditError {
    /// Nothing to report, or the options do not fit.
    #[error("{0}")]
    Empty(String),
    /// The work directory's configuration.
    #[error(transparent)]
    Load(#[from] crate::stages::LoadError),
    /// An artifact of a fresh stage cannot be read.
    #[error(transparent)]
    Artifact(#[from] crate::artifacts::ArtifactError),
    /// Writing the report.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Encoding or decoding an image of the report.
    #[error(transparent)]
    Image(#[from] crate::imageio::ImageError),
}

/// Escapes text for HTML element content and attribute values.
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            _ => o.push(c),
        }
    }
    o
}

/// Writes crops and panorama pages into the report folder while the data is collected.
struct FileSink<'a> {
    ctx: render::Ctx<'a>,
    crop_side: u32,
}

impl collect::Sink for FileSink<'_> {
    fn crop(
        &self,
        row: &MaskRow,
        erp: &projection::Rgb8,
        mask: &crate::masks::BitMask,
    ) -> Result<(), AuditError> {
        let img = assets::readable_crop(erp, mask, self.crop_side);
        let bytes = crate::imageio::jpeg_rgb("audit crop", &img, 88)?;
        write_atomic(&self.ctx.root.join(&row.crop), &bytes)?;
        Ok(())
    }

    fn panorama(&self, pano: &collect::Panorama, rows: &[MaskRow]) -> Result<(), AuditError> {
        let page = render::panorama_page(&self.ctx, pano, rows, &|c| {
            crate::stages::export::class_color(c as usize)
        });
        let path = self.ctx.root.join("pano").join(format!("{}.html", collect::slug(&pano.item)));
        write_atomic(&path, page.as_bytes())?;
        Ok(())
    }
}

/// Collects the report's data only (`curate audit --json`).
pub fn collect(out: &Path, config: &Config, gt: Option<&GtOptions>) -> Result<Report, AuditError> {
    collect::collect(out, config, gt, None)
}

/// Writes the report folder (default `OUT/audit/`, or the folder of `html_file`, whose name
/// the index takes): `index.html`, `lists/`, `pano/`, `assets/`.
pub fn write(
    out: &Path,
    config: &Config,
    gt: Option<&GtOptions>,
    html_file: Option<&Path>,
) -> Result<(PathBuf, Report), AuditError> {
    let work = WorkDir::new(out);
    let index =
        html_file.map(Path::to_path_buf).unwrap_or_else(|| work.audit_dir().join("index.html"));
    let root = std::path::absolute(index.parent().unwrap_or(Path::new(".")))
        .map_err(|e| AuditError::Empty(format!("{}: {e}", index.display())))?;
    let work_abs = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let vocab =
        crate::vocab::Vocabulary::load(&config.vocabulary.classes).map_err(AuditError::Empty)?;
    let classes: Vec<String> = vocab.names().to_vec();
    let ctx = render::Ctx {
        root: &root,
        report_id: crate::store::hash_bytes(work_abs.display().to_string().as_bytes()),
        work: &work_abs,
        classes: &classes,
    };
    // A report made before (other lists, other pages) is replaced whole.
    for sub in ["lists", "pano", "assets"] {
        let _ = std::fs::remove_dir_all(root.join(sub));
    }
    let sink = FileSink { ctx, crop_side: config.audit.crop_side };
    let report = collect::collect(out, config, gt, Some(&sink))?;
    let ctx = &sink.ctx;
    write_atomic(&root.join("assets/audit.js"), render::SCRIPT.as_bytes())?;
    let size = config.audit.page_size as usize;
    for (list, rows) in &report.lists {
        let all: Vec<&MaskRow> = rows.iter().collect();
        let mut by_class: BTreeMap<&str, Vec<&MaskRow>> = BTreeMap::new();
        for m in rows {
            if let Some(l) = &m.label {
                by_class.entry(l).or_default().push(m);
            }
        }
        let classes: Vec<String> = by_class.keys().map(|s| s.to_string()).collect();
        let mut pages: Vec<(Option<&str>, &[&MaskRow])> = vec![(None, &all)];
        pages.extend(by_class.iter().map(|(c, v)| (Some(*c), v.as_slice())));
        // Every class of the vocabulary gets a page 1 (links from the index never break).
        let empty: Vec<&MaskRow> = Vec::new();
        let missing: Vec<&String> =
            report.per_class.keys().filter(|c| !by_class.contains_key(c.as_str())).collect();
        pages.extend(missing.iter().map(|c| (Some(c.as_str()), empty.as_slice())));
        for (class, rows) in pages {
            let n = rows.len().div_ceil(size).max(1);
            for page in 1..=n {
                let html = render::list_page(ctx, *list, class, rows, page, size, &classes);
                write_atomic(&root.join(render::list_path(*list, class, page)), html.as_bytes())?;
            }
        }
    }
    write_atomic(&index, render::index(ctx, &report).as_bytes())?;
    Ok((index, report))
}
