//! `curate audit`: a static HTML report of what the verifier removed (or could not judge),
//! with crops, labels, the model's full replies and the panorama with the mask highlighted;
//! filterable by class and verdict, sortable; `--json` for scripts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::artifacts::{self, ItemView};
use crate::config::Config;
use crate::freshness::ItemStates;
use crate::imageio::{decode_rgb, jpeg_rgb};
use crate::masks::rle;
use crate::pipeline::{Mode, plan};
use crate::store::{StoreError, write_atomic};
use crate::workdir::WorkDir;
use projection::{Rgb8, resize_area};

/// Why the report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum AuditError {
    /// Nothing to report.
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
    /// Encoding an image of the report.
    #[error(transparent)]
    Image(#[from] crate::imageio::ImageError),
}

/// One listed mask.
#[derive(Debug, Clone, Serialize)]
pub struct Entry {
    /// `dataset/scene/image`.
    pub item: String,
    /// Mask id.
    pub mask: u32,
    /// Label asked about.
    pub label: String,
    /// Verdict.
    pub verdict: String,
    /// Dropped from the verified map.
    pub removed: bool,
    /// The model's full reply.
    pub reply: String,
    /// Why the request failed.
    pub error: Option<String>,
    /// Mask pixels.
    pub area: u64,
    /// Best match IoU of the label.
    pub match_iou: Option<f64>,
    /// The crop, relative to the report.
    pub crop: String,
    /// The panorama with the mask highlighted, relative to the report.
    pub panorama: String,
}

/// Per-class counts.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ClassRow {
    /// Labelled masks verified.
    pub verified: u64,
    /// Removed.
    pub removed: u64,
    /// Unparsed.
    pub unparsed: u64,
    /// Failed.
    pub failed: u64,
}

/// The report's data (also `--json`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Report {
    /// Items in the work directory.
    pub items: usize,
    /// Items with verdicts.
    pub verified_items: usize,
    /// SAM3 masks.
    pub sam3_masks: u64,
    /// Masks that got a label in `match`.
    pub labelled_masks: u64,
    /// Verdict counts.
    pub kept: u64,
    /// Removed.
    pub removed: u64,
    /// Unparsed.
    pub unparsed: u64,
    /// Failed.
    pub failed: u64,
    /// Per class.
    pub per_class: BTreeMap<String, ClassRow>,
    /// Removed, unparsed and failed masks.
    pub entries: Vec<Entry>,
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

fn slug(item: &str, mask: u32) -> String {
    format!("{}-{mask}", item.replace('/', "__"))
}

/// The panorama at half size with the mask tinted and outlined in red.
fn highlight(pano: &Rgb8, counts: &str, h: u32, w: u32) -> Option<Rgb8> {
    let m = rle::decode(counts, h, w).ok()?;
    let mut img = pano.clone();
    for (x, y) in m.pixels() {
        let p = img.pixel(x, y);
        img.set_pixel(x, y, [((p[0] as u32 + 255) / 2) as u8, (p[1] / 2), (p[2] / 2)]);
    }
    for y in 0..h {
        for x in 0..w {
            if m.get(x, y) {
                let edge = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)].iter().any(|(dx, dy)| {
                    let (nx, ny) = (
                        (x as i64 + dx).rem_euclid(w as i64) as u32,
                        (y as i64 + dy).clamp(0, h as i64 - 1) as u32,
                    );
                    !m.get(nx, ny)
                });
                if edge {
                    img.set_pixel(x, y, [255, 0, 0]);
                }
            }
        }
    }
    Some(resize_area(&img, (w / 2).max(1), (h / 2).max(1)))
}

/// Collects the report of the work directory `out`, judged with `config` (its effective
/// configuration: only fresh stages are shown), and copies its images into `assets`
/// (beside the HTML file).
pub fn collect(out: &Path, config: &Config, assets: Option<&Path>) -> Result<Report, AuditError> {
    use rayon::prelude::*;
    let work = WorkDir::new(out);
    let stages = plan(config, &Mode::Evaluate, &work)?;
    let items: Vec<ItemStates> = work
        .known_items()
        .into_par_iter()
        .map(|r| ItemStates::evaluate(&stages, &work, r))
        .collect();
    if items.is_empty() {
        return Err(AuditError::Empty(format!("{} has no processed items", out.display())));
    }
    let fresh = |item: &ItemStates, stage| item.state_of(stage).is_none();
    let mut r = Report { items: items.len(), ..Default::default() };
    for item in &items {
        let record = &item.record;
        let key = record.key().as_path();
        let dir = &item.dir;
        let masks = if fresh(item, artifacts::MASKS.stage()) {
            artifacts::MASKS.read(item)?
        } else {
            Vec::new()
        };
        r.sam3_masks += masks.len() as u64;
        let matches = if fresh(item, artifacts::MATCHES.stage()) {
            Some(artifacts::MATCHES.read(item)?)
        } else {
            None
        };
        if let Some(m) = &matches {
            r.labelled_masks += m.masks.iter().filter(|x| x.label.is_some()).count() as u64;
        }
        // A verify stage that failed keeps its artifacts for exactly this report.
        let verify_state = item.decision(artifacts::VERDICTS.stage()).map(|d| d.state());
        let readable = matches!(
            verify_state,
            Some(crate::freshness::State::Done | crate::freshness::State::Failed)
        );
        if !readable || !artifacts::VERDICTS.path(dir).is_file() {
            continue;
        }
        let verdicts = artifacts::VERDICTS.read(&Unchecked(item))?;
        r.verified_items += 1;
        let mut pano: Option<Rgb8> = None;
        for v in verdicts {
            let verdict = serde_json::to_value(v.verdict)
                .ok()
                .and_then(|x| x.as_str().map(str::to_string))
                .unwrap_or_default();
            let row = r.per_class.entry(v.label.clone()).or_default();
            row.verified += 1;
            match verdict.as_str() {
                "unparsed" => {
                    row.unparsed += 1;
                    r.unparsed += 1;
                }
                "failed" => {
                    row.failed += 1;
                    r.failed += 1;
                }
                _ => {}
            }
            if v.removed {
                row.removed += 1;
                r.removed += 1;
            } else if verdict != "failed" {
                r.kept += 1;
            }
            if !(v.removed || verdict == "unparsed" || verdict == "failed") {
                continue;
            }
            let s = slug(&key, v.mask);
            let ext = Path::new(&v.crop)
                .extension()
                .and_then(|e| e.to_str())
                .unwrap_or("jpg")
                .to_string();
            let (crop_rel, pano_rel) =
                (format!("assets/crops/{s}.{ext}"), format!("assets/panoramas/{s}.jpg"));
            if let Some(assets) = assets {
                let src = dir.join(&v.crop);
                if let Ok(bytes) = std::fs::read(&src) {
                    write_atomic(&assets.join(format!("crops/{s}.{ext}")), &bytes)?;
                }
                if pano.is_none() {
                    pano = projection::Erp::new(config.erp.width)
                        .ok()
                        .and_then(|erp| crate::imageio::load_erp(&record.rgb, erp, 0).ok())
                        .map(|l| l.rgb)
                        .or_else(|| decode_rgb(&record.rgb).ok());
                }
                if let (Some(p), Some(m)) = (&pano, masks.iter().find(|m| m.id == v.mask))
                    && let Some(img) = highlight(
                        p,
                        &m.segmentation.counts,
                        m.segmentation.size[0],
                        m.segmentation.size[1],
                    )
                {
                    let bytes = jpeg_rgb("highlight", &img, 85)?;
                    write_atomic(&assets.join(format!("panoramas/{s}.jpg")), &bytes)?;
                }
            }
            let area = masks.iter().find(|m| m.id == v.mask).map_or(0, |m| m.area);
            let match_iou = matches
                .as_ref()
                .and_then(|m| m.masks.iter().find(|x| x.mask == v.mask))
                .map(|x| x.best_iou);
            r.entries.push(Entry {
                item: key.clone(),
                mask: v.mask,
                label: v.label,
                verdict,
                removed: v.removed,
                reply: v.reply,
                error: v.error,
                area,
                match_iou,
                crop: crop_rel,
                panorama: pano_rel,
            });
        }
    }
    Ok(r)
}

const STYLE: &str = "body{font:14px/1.4 system-ui,sans-serif;margin:24px;color:#222}h1{font-size:22px}table{border-collapse:collapse;margin:12px 0}th,td{border:1px solid #ccc;padding:4px 8px;vertical-align:top;text-align:left}th{background:#f3f3f3;cursor:pointer}td.num{text-align:right}pre{white-space:pre-wrap;max-width:520px;margin:0;font-size:12px}img.crop{max-width:256px;max-height:256px}.verdict-incorrect{color:#b00}.verdict-unparsed,.verdict-failed{color:#a60}#filters{margin:12px 0}label{margin-right:16px}";

const SCRIPT: &str = r#"(function(){
function rows(){return Array.prototype.slice.call(document.querySelectorAll('#masks tbody tr'));}
function apply(){
  var c=document.getElementById('f-class').value, v=document.getElementById('f-verdict').value, n=0;
  rows().forEach(function(r){var ok=(!c||r.dataset.label===c)&&(!v||r.dataset.verdict===v);r.style.display=ok?'':'none';if(ok)n++;});
  document.getElementById('shown').textContent=String(n);
}
function sortBy(i,num){
  var tb=document.querySelector('#masks tbody'), rs=rows(), th=document.querySelectorAll('#masks th')[i], dir=th.dataset.dir==='asc'?'desc':'asc';
  th.dataset.dir=dir;
  rs.sort(function(a,b){var x=a.cells[i].dataset.key||a.cells[i].textContent, y=b.cells[i].dataset.key||b.cells[i].textContent;
    if(num){x=parseFloat(x)||0;y=parseFloat(y)||0;} var r=x<y?-1:x>y?1:0; return dir==='asc'?r:-r;});
  rs.forEach(function(r){tb.appendChild(r);});
}
document.getElementById('f-class').addEventListener('change',apply);
document.getElementById('f-verdict').addEventListener('change',apply);
Array.prototype.forEach.call(document.querySelectorAll('#masks th[data-sort]'),function(th,i){th.addEventListener('click',function(){sortBy(Number(th.dataset.col),th.dataset.sort==='num');});});
var h=new URLSearchParams(location.hash.slice(1));
if(h.get('class'))document.getElementById('f-class').value=h.get('class');
if(h.get('verdict'))document.getElementById('f-verdict').value=h.get('verdict');
apply();
document.body.dataset.ready='1';
})();"#;

/// Renders the HTML page (every text from the model or the data is escaped).
pub fn html(r: &Report) -> String {
    let pct = |a: u64, b: u64| {
        if b == 0 { "-".to_string() } else { format!("{:.1}%", 100.0 * a as f64 / b as f64) }
    };
    let mut s = String::new();
    s.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>curate audit</title>");
    s.push_str(&format!(
        "<style>{STYLE}</style></head><body>\n<h1>curate audit: removed and unjudged masks</h1>\n"
    ));
    s.push_str("<h2>Run summary</h2>\n<table id=\"summary\"><tbody>\n");
    for (k, v) in [
        ("panoramas", r.items as u64),
        ("panoramas verified", r.verified_items as u64),
        ("SAM3 masks", r.sam3_masks),
        ("masks labelled by matching", r.labelled_masks),
        ("kept by the verifier", r.kept),
        ("removed", r.removed),
        ("unparsed", r.unparsed),
        ("failed", r.failed),
    ] {
        s.push_str(&format!("<tr><th>{}</th><td class=\"num\">{v}</td></tr>\n", escape(k)));
    }
    s.push_str("</tbody></table>\n<h2>Removal rate per class</h2>\n<table id=\"classes\"><thead><tr><th>class</th><th>verified</th><th>removed</th><th>rate</th><th>unparsed</th><th>failed</th></tr></thead><tbody>\n");
    for (c, row) in &r.per_class {
        s.push_str(&format!(
            "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>\n",
            escape(c),
            row.verified,
            row.removed,
            pct(row.removed, row.verified),
            row.unparsed,
            row.failed
        ));
    }
    s.push_str("</tbody></table>\n<h2>Masks</h2>\n<div id=\"filters\"><label>class <select id=\"f-class\"><option value=\"\">all</option>");
    let classes: std::collections::BTreeSet<&str> =
        r.entries.iter().map(|e| e.label.as_str()).collect();
    for c in classes {
        s.push_str(&format!("<option value=\"{0}\">{0}</option>", escape(c)));
    }
    s.push_str(
        "</select></label><label>verdict <select id=\"f-verdict\"><option value=\"\">all</option>",
    );
    for v in ["incorrect", "unparsed", "failed"] {
        s.push_str(&format!("<option value=\"{v}\">{v}</option>"));
    }
    s.push_str(&format!(
        "</select></label>showing <span id=\"shown\">{}</span> of {}</div>\n",
        r.entries.len(),
        r.entries.len()
    ));
    s.push_str("<table id=\"masks\"><thead><tr><th>crop</th><th data-sort=\"text\" data-col=\"1\">panorama / mask</th><th data-sort=\"text\" data-col=\"2\">label</th><th data-sort=\"text\" data-col=\"3\">verdict</th><th data-sort=\"num\" data-col=\"4\">area</th><th data-sort=\"num\" data-col=\"5\">match IoU</th><th>model reply</th></tr></thead><tbody>\n");
    for e in &r.entries {
        let reply = match &e.error {
            Some(err) if e.reply.is_empty() => format!("(no reply) {err}"),
            Some(err) => format!("{}\n(error) {err}", e.reply),
            None => e.reply.clone(),
        };
        s.push_str(&format!(
            "<tr data-label=\"{label}\" data-verdict=\"{verdict}\"><td><img class=\"crop\" src=\"{crop}\" alt=\"crop of mask {mask}\"></td><td data-key=\"{item}/{mask:06}\"><a href=\"{pano}\">{item}</a><br>mask {mask}</td><td>{label}</td><td class=\"verdict-{verdict}\">{verdict}{removed}</td><td class=\"num\" data-key=\"{area}\">{area}</td><td class=\"num\" data-key=\"{iou}\">{iou}</td><td><pre>{reply}</pre></td></tr>\n",
            label = escape(&e.label),
            verdict = escape(&e.verdict),
            crop = escape(&e.crop),
            pano = escape(&e.panorama),
            item = escape(&e.item),
            mask = e.mask,
            removed = if e.removed { " (removed)" } else { "" },
            area = e.area,
            iou = e.match_iou.map_or("-".to_string(), |v| format!("{v:.3}")),
            reply = escape(&reply),
        ));
    }
    s.push_str(&format!("</tbody></table>\n<script>{SCRIPT}</script>\n</body></html>\n"));
    s
}

/// Reads a failed verify stage's verdicts: they are kept for this report although the
/// stage is not fresh.
struct Unchecked<'a>(&'a ItemStates);

impl ItemView for Unchecked<'_> {
    fn item_dir(&self) -> &Path {
        &self.0.dir
    }

    fn item_name(&self) -> String {
        self.0.item_name()
    }

    fn state_of(&self, _: crate::stages::StageId) -> Option<String> {
        None
    }
}

/// Writes the report folder: `index.html` (or `html`) with `assets/` beside it.
pub fn write(
    out: &Path,
    config: &Config,
    html_file: Option<&Path>,
) -> Result<(PathBuf, Report), AuditError> {
    let page = html_file
        .map(Path::to_path_buf)
        .unwrap_or_else(|| WorkDir::new(out).audit_dir().join("index.html"));
    let dir = page.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    let report = collect(out, config, Some(&dir.join("assets")))?;
    write_atomic(&page, html(&report).as_bytes())?;
    Ok((page, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_text_is_escaped() {
        assert_eq!(
            escape("<script>alert('x')</script> & \"q\""),
            "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; &amp; &quot;q&quot;"
        );
        let r = Report {
            entries: vec![Entry {
                item: "synth/a/b".into(),
                mask: 3,
                label: "sofa\"><img src=x onerror=alert(1)>".into(),
                verdict: "incorrect".into(),
                removed: true,
                reply: "<script>document.title='pwned'</script>".into(),
                error: None,
                area: 10,
                match_iou: Some(0.8),
                crop: "assets/crops/x.jpg".into(),
                panorama: "assets/panoramas/x.jpg".into(),
            }],
            ..Default::default()
        };
        let page = html(&r);
        assert!(!page.contains("<script>document.title"));
        assert!(!page.contains("<img src=x"));
        assert!(page.contains("&lt;script&gt;document.title=&#39;pwned&#39;&lt;/script&gt;"));
        assert_eq!(page.matches("<script>").count(), 1, "only the report's own script");
    }
}
