//! The Label Studio layout (`--format label-studio`) and the way back (`curate review
//! import --format label-studio`): tasks whose predictions are the packed labels as brush
//! regions, the labelling config with the classes' colours, and a Label Studio JSON export
//! of the corrected regions turned into pixel overrides.
//!
//! Label Studio's rules, read from its source (HumanSignal/label-studio):
//! `web/libs/editor/src/regions/BrushRegion.jsx` @ 0dcc925 (a brush result is
//! `original_width`, `original_height`, `image_rotation`, `value: {format: "rle", rle: [...],
//! brushlabels: [...]}`), `web/libs/editor/src/utils/canvas.js` @ c129332 (`RLE2Region`:
//! the RLE decodes into the image's RGBA data, a pixel is painted where its alpha is set),
//! `label_studio/io_storages/localfiles/views.py` @ 03de7d6 (`/data/local-files/?d=PATH`
//! serves `LOCAL_FILES_DOCUMENT_ROOT/PATH` when `LOCAL_FILES_SERVING_ENABLED` and a Local
//! Files storage of the project holds its folder), `label_studio/core/settings/base.py` and
//! `core/utils/params.py` @ 0012445 (both settings read as `LABEL_STUDIO_<NAME>` or
//! `<NAME>`).

pub mod rle;

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::import::{ImportBy, Imported};
use super::{Item, PackError, PackOptions, Written};
use crate::config::Config;
use crate::freshness::ItemStates;
use crate::stages::export::class_color;
use crate::store::write_atomic;
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;

/// The control tag's name in the labelling config (`from_name` of every result).
pub const FROM_NAME: &str = "tag";
/// The image tag's name (`to_name`).
pub const TO_NAME: &str = "image";
/// The tasks file.
pub const TASKS: &str = "tasks.json";
/// The labelling config.
pub const CONFIG: &str = "labeling-config.xml";
/// A pixel belongs to a brush region where its alpha is at least this (more than half
/// covered: the edge of an antialiased stroke counts where it is mostly painted).
pub const ALPHA_THRESHOLD: u8 = 128;

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// `labeling-config.xml`: the image and one brush label per class, in id order, with its
/// `classes.json` colour.
pub fn config_xml(vocab: &Vocabulary) -> String {
    let mut s = String::from("<View>\n");
    s.push_str(&format!("  <Image name=\"{TO_NAME}\" value=\"$image\" zoom=\"true\"/>\n"));
    s.push_str(&format!("  <BrushLabels name=\"{FROM_NAME}\" toName=\"{TO_NAME}\">\n"));
    for (id, name) in vocab.names().iter().enumerate() {
        let [r, g, b] = class_color(id);
        s.push_str(&format!(
            "    <Label value=\"{}\" background=\"#{r:02x}{g:02x}{b:02x}\"/>\n",
            xml_escape(name)
        ));
    }
    s.push_str("  </BrushLabels>\n</View>\n");
    s
}

/// Percent-encodes a path for the `d` query parameter (everything but unreserved
/// characters and `/`).
fn query_escape(s: &str) -> String {
    let mut out = String::new();
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~/".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// The pack's folder relative to Label Studio's `LOCAL_FILES_DOCUMENT_ROOT`
/// (`--label-studio-root`; without it the document root is the pack itself), with a
/// trailing `/` unless empty.
pub(super) fn url_prefix(opts: &PackOptions) -> Result<String, PackError> {
    let Some(root) = &opts.label_studio_root else { return Ok(String::new()) };
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let (to, root_abs) = (abs(&opts.to), abs(root));
    let rel = to.strip_prefix(&root_abs).map_err(|_| {
        PackError::Usage(format!(
            "--label-studio-root {}: the pack {} is not inside it; Label Studio serves only \
             files under its LOCAL_FILES_DOCUMENT_ROOT",
            root.display(),
            opts.to.display()
        ))
    })?;
    let parts: Vec<String> = rel
        .components()
        .map(|c| match c {
            std::path::Component::Normal(p) => p.to_str().map(str::to_string).ok_or(()),
            _ => Err(()),
        })
        .collect::<Result<_, _>>()
        .map_err(|()| {
            PackError::Usage(format!(
                "--label-studio-root: {} is not a plain UTF-8 path below it",
                rel.display()
            ))
        })?;
    if parts.is_empty() {
        return Err(PackError::Usage(
            "--label-studio-root is the pack itself: leave the option out for that".into(),
        ));
    }
    Ok(format!("{}/", parts.join("/")))
}

/// A brush result (one region of one class).
#[derive(Debug, Serialize)]
struct BrushResult<'a> {
    id: String,
    #[serde(rename = "type")]
    kind: &'static str,
    from_name: &'static str,
    to_name: &'static str,
    original_width: u32,
    original_height: u32,
    image_rotation: u32,
    value: BrushValue<'a>,
}

#[derive(Debug, Serialize)]
struct BrushValue<'a> {
    format: &'static str,
    rle: Vec<u8>,
    brushlabels: [&'a str; 1],
}

#[derive(Debug, Serialize)]
struct Prediction<'a> {
    model_version: String,
    result: Vec<BrushResult<'a>>,
}

/// The task's data: `image` for the config's `$image`; the rest tells the import which item
/// and which labels the task was made from.
#[derive(Debug, Serialize, Deserialize)]
struct TaskData {
    image: String,
    curate_item: String,
    curate_base: String,
    #[serde(default)]
    split: String,
    #[serde(default)]
    dataset: String,
    #[serde(default)]
    scene_id: String,
    #[serde(default)]
    image_id: String,
}

#[derive(Debug, Serialize)]
struct Task<'a> {
    data: TaskData,
    predictions: [Prediction<'a>; 1],
}

/// One item's task, as a line of `tasks.json`: a prediction with one brush region per
/// (instance, class) pair of the labelled pixels, in order of first appearance.
pub(super) fn task_line(
    item: &Item,
    sem: &[u8],
    inst: &[u16],
    base_fingerprint: String,
    vocab: &Vocabulary,
    prefix: &str,
    model_version: String,
) -> Result<String, PackError> {
    let (w, h) = (item.label_w, item.label_h);
    if u64::from(w) * u64::from(h) * 4 > u64::from(u32::MAX) {
        return Err(PackError::Usage(format!(
            "{}: {w}×{h} labels are too large for Label Studio's brush RLE (a 32-bit count)",
            item.key()
        )));
    }
    // Runs of equal (instance, class), row-major, gathered per region.
    let mut order: Vec<(u16, u8)> = Vec::new();
    let mut runs: BTreeMap<(u16, u8), Vec<(u64, u64)>> = BTreeMap::new();
    let mut i = 0usize;
    while i < sem.len() {
        let key = (inst[i], sem[i]);
        let start = i;
        while i < sem.len() && (inst[i], sem[i]) == key {
            i += 1;
        }
        if key.1 == 255 {
            continue;
        }
        let e = runs.entry(key).or_insert_with(|| {
            order.push(key);
            Vec::new()
        });
        e.push((start as u64, (i - start) as u64));
    }
    let result = order
        .iter()
        .enumerate()
        .map(|(n, key)| BrushResult {
            id: format!("r{}", n + 1),
            kind: "brushlabels",
            from_name: FROM_NAME,
            to_name: TO_NAME,
            original_width: w,
            original_height: h,
            image_rotation: 0,
            value: BrushValue {
                format: "rle",
                rle: rle::encode_region(w, h, &runs[key]),
                brushlabels: [vocab.name(usize::from(key.1))],
            },
        })
        .collect();
    let r = &item.states.record;
    let image = format!("{prefix}images/{}.{}", item.name, item.image.ext());
    let task = Task {
        data: TaskData {
            image: format!("/data/local-files/?d={}", query_escape(&image)),
            curate_item: item.name.clone(),
            curate_base: base_fingerprint,
            split: item.split.name().to_string(),
            dataset: r.dataset.clone(),
            scene_id: r.scene_id.clone(),
            image_id: r.image_id.clone(),
        },
        predictions: [Prediction { model_version, result }],
    };
    serde_json::to_string(&task).map_err(|source| PackError::Json { what: TASKS, source })
}

/// `tasks.json` (a JSON list, one task a line) and `labeling-config.xml`.
pub(super) fn write_index(
    dir: &Path,
    written: &[Written],
    vocab: &Vocabulary,
) -> Result<(), PackError> {
    let lines: Vec<&str> = written.iter().filter_map(|w| w.ls_task.as_deref()).collect();
    let text = format!("[\n{}\n]\n", lines.join(",\n"));
    write_atomic(&dir.join(TASKS), text.as_bytes())?;
    write_atomic(&dir.join(CONFIG), config_xml(vocab).as_bytes())?;
    Ok(())
}

// ---- the way back ----

#[derive(Debug, Deserialize)]
struct ExportTask {
    #[serde(default)]
    id: Option<serde_json::Value>,
    #[serde(default)]
    data: serde_json::Map<String, serde_json::Value>,
    #[serde(default)]
    annotations: Vec<ExportAnnotation>,
}

#[derive(Debug, Deserialize)]
struct ExportAnnotation {
    #[serde(default)]
    id: Option<serde_json::Value>,
    #[serde(default)]
    was_cancelled: bool,
    #[serde(default)]
    result: Vec<serde_json::Value>,
}

/// An annotated task, matched to its item by name, to decode once the item is known.
struct Annotated {
    what: String,
    base: String,
    annotation: ExportAnnotation,
}

fn id_text(v: &Option<serde_json::Value>) -> String {
    match v {
        Some(serde_json::Value::String(s)) => s.clone(),
        Some(v) => v.to_string(),
        None => "?".into(),
    }
}

/// Reads a Label Studio JSON export (Export → JSON of a project made from `curate pack
/// --format label-studio`) and records each annotated task's regions, painted in the
/// order of its results (a later region over an earlier one), as the item's pixel
/// override. Tasks without annotation are left alone; everything is checked before
/// anything is written.
pub fn import(
    work: &WorkDir,
    config: &Config,
    export: &Path,
    by: &ImportBy<'_>,
) -> Result<Imported, PackError> {
    let bad = |detail: String| PackError::Usage(format!("{}: {detail}", export.display()));
    let vocab = Vocabulary::load(&config.vocabulary.classes).map_err(PackError::Usage)?;
    let text = std::fs::read(export).map_err(|e| bad(e.to_string()))?;
    let tasks: Vec<ExportTask> = serde_json::from_slice(&text).map_err(|e| {
        bad(format!(
            "not a Label Studio JSON export ({e}); export the project as \"JSON\" (a list of \
             tasks with annotations), not JSON-MIN or CSV"
        ))
    })?;
    let mut entries: Vec<(String, Annotated)> = Vec::new();
    let mut unannotated = 0;
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    for task in tasks {
        let tid = format!("task {}", id_text(&task.id));
        let field = |k: &str| task.data.get(k).and_then(|v| v.as_str()).map(str::to_string);
        let (Some(name), Some(base)) = (field("curate_item"), field("curate_base")) else {
            return Err(bad(format!(
                "{tid}: its data has no curate_item / curate_base; import only tasks made by \
                 `curate pack --format label-studio` (tasks.json), with their data kept"
            )));
        };
        let what = format!("{tid} ({name})");
        if let Some(other) = seen.insert(name.clone(), tid.clone()) {
            return Err(bad(format!(
                "{other} and {tid} are both {name}; keep one task per panorama (the project was \
                 imported twice?)"
            )));
        }
        let mut live: Vec<ExportAnnotation> =
            task.annotations.into_iter().filter(|a| !a.was_cancelled).collect();
        match live.len() {
            0 => unannotated += 1,
            1 => {
                let annotation = live.remove(0);
                entries.push((name, Annotated { what, base, annotation }));
            }
            n => {
                let ids: Vec<String> = live.iter().map(|a| id_text(&a.id)).collect();
                return Err(bad(format!(
                    "{what} has {n} annotations ({}); keep one per task (delete or cancel the \
                     others in Label Studio) and export again",
                    ids.join(", ")
                )));
            }
        }
    }
    let mut report = super::import::import_maps(
        work,
        config,
        entries,
        |name, a| {
            Some(bad(format!(
                "{}: {name} is no item of {}; import the export into the work directory the \
                 pack was made from",
                a.what,
                work.root().display()
            )))
        },
        |a, states| decode(a, states, config, &vocab).map_err(bad),
        by,
    )?;
    report.unannotated = Some(unannotated);
    Ok(report)
}

/// One annotation painted into a map at the working size.
fn decode(
    a: &Annotated,
    states: &ItemStates,
    config: &Config,
    vocab: &Vocabulary,
) -> Result<Vec<u8>, String> {
    let what = &a.what;
    let source = crate::stages::export::label_source(config);
    let base = super::import::base_map(states, source, config).map_err(|e| e.to_string())?;
    if super::import::base_fingerprint(&base, config) != a.base {
        return Err(format!(
            "{what}: the item's {source} labels changed since the pack (a rerun, or a review \
             applied); pack again, redo the corrections on the new tasks, and import that export"
        ));
    }
    let (w, h) = super::import::label_size(states, config).map_err(|e| e.to_string())?;
    let mut map = vec![255u8; w as usize * h as usize];
    let annotation = format!("annotation {}", id_text(&a.annotation.id));
    for (n, r) in a.annotation.result.iter().enumerate() {
        let rid = r.get("id").and_then(|v| v.as_str()).unwrap_or("?");
        let at = format!("{what}, {annotation}, result {} (id {rid})", n + 1);
        let str_of = |k: &str| r.get(k).and_then(|v| v.as_str()).unwrap_or("");
        let kind = str_of("type");
        if !kind.eq_ignore_ascii_case("brushlabels") {
            return Err(format!(
                "{at}: a `{kind}` result; only brush regions (brushlabels) can become labels — \
                 remove it or use the pack's labelling config"
            ));
        }
        if (str_of("from_name"), str_of("to_name")) != (FROM_NAME, TO_NAME) {
            return Err(format!(
                "{at}: from_name/to_name `{}`/`{}`, expected `{FROM_NAME}`/`{TO_NAME}` (the \
                 pack's labeling-config.xml)",
                str_of("from_name"),
                str_of("to_name")
            ));
        }
        let dim = |k: &str| r.get(k).and_then(|v| v.as_u64());
        let (rw, rh) = (dim("original_width"), dim("original_height"));
        if (rw, rh) != (Some(u64::from(w)), Some(u64::from(h))) {
            return Err(format!(
                "{at}: drawn on a {}×{} image, but the item's labels are {w}×{h}; annotate the \
                 images the pack holds (images/), unresized",
                rw.map_or("?".into(), |v| v.to_string()),
                rh.map_or("?".into(), |v| v.to_string())
            ));
        }
        let value = r.get("value").cloned().unwrap_or_default();
        if value.get("format").and_then(|v| v.as_str()) != Some("rle") {
            return Err(format!("{at}: value.format is not \"rle\""));
        }
        let labels: Vec<&str> = value
            .get("brushlabels")
            .and_then(|v| v.as_array())
            .map(|a| a.iter().filter_map(|l| l.as_str()).collect())
            .unwrap_or_default();
        let [label] = labels[..] else {
            return Err(format!(
                "{at}: {} labels ({}); give each brush region exactly one",
                labels.len(),
                labels.join(", ")
            ));
        };
        let class = match vocab.id(label) {
            Some(id) if id < 255 => id as u8,
            _ => {
                return Err(format!(
                    "{at}: `{label}` is not a class of this work directory's vocabulary; use the \
                     pack's labelling config (its labels are the classes) or rename the label"
                ));
            }
        };
        let bytes: Vec<u8> = value
            .get("rle")
            .and_then(|v| v.as_array())
            .map(|a| a.iter().map(|b| b.as_u64().and_then(|b| u8::try_from(b).ok())).collect())
            .unwrap_or(None)
            .ok_or_else(|| format!("{at}: value.rle is not a list of bytes"))?;
        let alpha = rle::decode_alpha(&bytes, w, h).map_err(|e| format!("{at}: {e}"))?;
        for (m, a) in map.iter_mut().zip(alpha) {
            if a >= ALPHA_THRESHOLD {
                *m = class;
            }
        }
    }
    super::import::to_working(map, (w, h), config, states, what).map_err(|e| e.to_string())
}
