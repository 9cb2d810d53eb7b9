//! The Pascal VOC segmentation layout as CVAT imports and exports it ("Segmentation mask
//! 1.1", read through Datumaro's `voc` format), and the way back: `curate review import
//! --format voc` turns the masks a person corrected there into pixel overrides.
//!
//! Datumaro's rules, read from its source (openvinotoolkit/datumaro @ 3d533b9,
//! `plugins/data_formats/voc/{format,base}.py`, `util/mask_tools.py`): `labelmap.txt` has
//! one `name:r,g,b:parts:actions` line per label (exactly four `:`-separated fields, `#`
//! comments); a `SegmentationClass/<id>.png` is decoded as colour and every colour is
//! looked up in the label map — a colour it does not declare stops the import ("Undeclared
//! color"). So curate's ignore value 255 is painted in the colour of a declared label,
//! `background` (0, 0, 0), which is what CVAT itself writes first in every label map it
//! exports and treats as "no annotation". Class k is painted with `class_color(k)`, the
//! colour of `labels/classes.json`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::split::Split;
use super::{Item, PackError};
use crate::config::Config;
use crate::freshness::ItemStates;
use crate::overrides::{ItemOverrides, KEEP, PixelPatch, Provenance};
use crate::pipeline::{Mode, plan};
use crate::stages::StageId;
use crate::stages::export::{LabelSource, class_color, label_source};
use crate::store::{hash_bytes, write_atomic};
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;

/// The label CVAT reads as "no annotation"; curate's 255 (ignore) is painted in its colour.
pub const BACKGROUND: &str = "background";
/// Its colour.
pub const BACKGROUND_RGB: [u8; 3] = [0, 0, 0];
/// Where the patches of `review import` go, relative to the item directory.
pub const PATCH_FILE: &str = "overrides/pixels.png";

/// A label map painted for `SegmentationClass/`: class k in `class_color(k)`, 255 black.
pub fn paint(sem: &[u8]) -> Vec<u8> {
    let mut lut = [BACKGROUND_RGB; 256];
    for (k, c) in lut.iter_mut().enumerate().take(255) {
        *c = class_color(k);
    }
    sem.iter().flat_map(|&v| lut[v as usize]).collect()
}

/// `labelmap.txt`: `background` first, then every class in id order with its colour.
pub fn labelmap(vocab: &Vocabulary) -> Result<String, PackError> {
    let mut seen: BTreeMap<[u8; 3], String> = BTreeMap::new();
    seen.insert(BACKGROUND_RGB, BACKGROUND.into());
    let mut text = String::from("# label:color_rgb:parts:actions\n");
    text.push_str(&format!("{BACKGROUND}:0,0,0::\n"));
    for (id, name) in vocab.names().iter().enumerate() {
        if name.contains(':') || name.contains('\n') || name == BACKGROUND {
            return Err(PackError::Usage(format!(
                "--format voc: class {id} `{name}` cannot be a VOC label name (it holds `:` or \
                 is `{BACKGROUND}`); rename it in the vocabulary"
            )));
        }
        let c = class_color(id);
        if let Some(other) = seen.insert(c, name.clone()) {
            return Err(PackError::Usage(format!(
                "--format voc: classes `{other}` and `{name}` would share the colour {c:?}"
            )));
        }
        text.push_str(&format!("{name}:{},{},{}::\n", c[0], c[1], c[2]));
    }
    Ok(text)
}

/// `labelmap.txt` and `ImageSets/Segmentation/{train,val}.txt` (one image id per line).
pub(super) fn write_index(dir: &Path, items: &[Item], vocab: &Vocabulary) -> Result<(), PackError> {
    write_atomic(&dir.join("labelmap.txt"), labelmap(vocab)?.as_bytes())?;
    write_atomic(&dir.join("cvat-labels.json"), &cvat_labels(vocab)?)?;
    for split in Split::ALL {
        let mut text = String::new();
        for item in items.iter().filter(|i| i.split == split) {
            text.push_str(&item.name);
            text.push('\n');
        }
        write_atomic(
            &dir.join(format!("ImageSets/Segmentation/{}.txt", split.name())),
            text.as_bytes(),
        )?;
    }
    Ok(())
}

/// `cvat-labels.json`: the classes in CVAT's raw label format (the "Raw" tab of a task's or
/// project's label constructor, and the `labels` of its REST API): one mask label per class,
/// in id order, with its `classes.json` colour as `#rrggbb`. `background` is not a label:
/// CVAT adds it to every "Segmentation mask" label map itself.
pub fn cvat_labels(vocab: &Vocabulary) -> Result<Vec<u8>, PackError> {
    #[derive(serde::Serialize)]
    struct Label<'a> {
        name: &'a str,
        color: String,
        #[serde(rename = "type")]
        kind: &'static str,
        attributes: [(); 0],
    }
    let labels: Vec<Label<'_>> = vocab
        .names()
        .iter()
        .enumerate()
        .map(|(id, name)| {
            let [r, g, b] = class_color(id);
            Label { name, color: format!("#{r:02x}{g:02x}{b:02x}"), kind: "mask", attributes: [] }
        })
        .collect();
    super::json_bytes("cvat-labels.json", &labels)
}

/// A label map parsed by Datumaro's rules: colour → curate's value (class id, 255 for
/// `background`).
fn parse_labelmap(path: &Path, vocab: &Vocabulary) -> Result<BTreeMap<[u8; 3], u8>, PackError> {
    let bad = |detail: String| PackError::Usage(format!("{}: {detail}", path.display()));
    let text =
        std::fs::read_to_string(path).map_err(|e| bad(format!("{e}; is this a VOC export?")))?;
    let mut colors = BTreeMap::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(':').collect();
        if fields.len() != 4 {
            return Err(bad(format!(
                "line {}: {} `:`-separated fields, expected 4 (name:r,g,b:parts:actions)",
                n + 1,
                fields.len()
            )));
        }
        let name = fields[0];
        let rgb: Vec<u8> = fields[1].split(',').filter_map(|c| c.trim().parse().ok()).collect();
        let [r, g, b] = rgb[..] else {
            return Err(bad(format!("line {}: label `{name}` has no r,g,b colour", n + 1)));
        };
        let value = if name == BACKGROUND {
            255
        } else {
            match vocab.id(name) {
                Some(id) if id < 254 => id as u8,
                _ => {
                    return Err(bad(format!(
                        "line {}: `{name}` is not a class of this work directory's vocabulary \
                         (an annotation tool may add labels; map them to curate's classes first)",
                        n + 1
                    )));
                }
            }
        };
        if let Some(old) = colors.insert([r, g, b], value)
            && old != value
        {
            return Err(bad(format!(
                "line {}: the colour {r},{g},{b} is given to two labels",
                n + 1
            )));
        }
    }
    Ok(colors)
}

/// What `review import` found and recorded.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Imported {
    /// Masks read from `SegmentationClass/`.
    pub files: usize,
    /// Items whose pixel overrides changed.
    pub items_changed: usize,
    /// Pixels that differ from the labels curate exported, over all items.
    pub pixels: u64,
    /// Files that name no item of the work directory.
    pub unmatched: Vec<String>,
}

/// One item's imported mask, checked, before anything is written.
struct Patch {
    dir: PathBuf,
    patch: Vec<u8>,
    pixels: u64,
}

/// Reads the corrected masks of a VOC folder `voc` (a `curate pack --format voc` edited in
/// CVAT and exported again as "Segmentation mask 1.1", or the same files edited by any
/// tool) and records, per item, the pixels that differ from the labels curate exported as a
/// pixel override. Everything is checked before anything is written.
pub fn import(
    work: &WorkDir,
    config: &Config,
    voc: &Path,
    source_note: Option<&str>,
    who: Option<&str>,
    why: Option<&str>,
) -> Result<Imported, PackError> {
    let vocab = Vocabulary::load(&config.vocabulary.classes).map_err(PackError::Usage)?;
    let colors = parse_labelmap(&voc.join("labelmap.txt"), &vocab)?;
    let seg = voc.join("SegmentationClass");
    let mut files: BTreeMap<String, PathBuf> = BTreeMap::new();
    for e in std::fs::read_dir(&seg)
        .map_err(|e| PackError::Usage(format!("{}: {e}; is this a VOC export?", seg.display())))?
    {
        let path = e.map_err(|e| PackError::Usage(format!("{}: {e}", seg.display())))?.path();
        if path.extension().and_then(|x| x.to_str()) == Some("png")
            && let Some(stem) = path.file_stem().and_then(|s| s.to_str())
        {
            files.insert(stem.to_string(), path);
        }
    }
    let stages = plan(config, &Mode::Evaluate, work)?;
    let source = label_source(config);
    let needed = if source == LabelSource::Verified { StageId::Verify } else { StageId::Match };
    let (w, h) = (config.erp.width, config.erp.width / 2);
    let states: Vec<ItemStates> = work
        .known_items()
        .into_par_iter()
        .map(|r| ItemStates::evaluate(&stages, work, r))
        .collect();
    let mut by_name: BTreeMap<String, ItemStates> = BTreeMap::new();
    for s in states {
        by_name.insert(super::item_name(&s.record.key()), s);
    }
    let mut report = Imported { files: files.len(), ..Default::default() };
    let mut work_items = Vec::new();
    for (name, path) in &files {
        match by_name.remove(name) {
            Some(s) => work_items.push((s, path.clone())),
            None => report.unmatched.push(name.clone()),
        }
    }
    let checked: Vec<Result<Patch, PackError>> = work_items
        .into_par_iter()
        .map(|(states, path)| {
            let key = states.record.key().as_path();
            if !states.decision(needed).is_some_and(|d| d.is_fresh()) {
                return Err(PackError::Usage(format!(
                    "{key}: its {source} map is not fresh; run `curate run` first, then import"
                )));
            }
            let edited = unpaint(&path, &colors, w, h, config, &states)?;
            let base = super::working_map(&states, source, config, false)?;
            let mut pixels = 0u64;
            let patch: Vec<u8> = edited
                .iter()
                .zip(&base)
                .map(|(&e, &b)| {
                    if e == b {
                        KEEP
                    } else {
                        pixels += 1;
                        e
                    }
                })
                .collect();
            Ok(Patch { dir: states.dir.clone(), patch, pixels })
        })
        .collect();
    let checked: Vec<Patch> = checked.into_iter().collect::<Result<_, _>>()?;
    let when = crate::timefmt::iso_utc(crate::timefmt::now_unix_ms());
    let write = || -> Result<usize, PackError> {
        let mut changed = 0;
        for p in &checked {
            let mut ov = ItemOverrides::read(&p.dir)
                .map_err(|e| PackError::Usage(e.to_string()))?
                .unwrap_or_default();
            let before = ov.clone();
            if p.pixels == 0 {
                ov.pixels = None;
            } else {
                let gray = projection::Gray8::from_raw(w, h, p.patch.clone())
                    .map_err(|e| PackError::Usage(format!("the patch: {e}")))?;
                let bytes = crate::imageio::png_gray(PATCH_FILE, &gray).map_err(|source| {
                    PackError::Image { item: p.dir.display().to_string(), source }
                })?;
                let hash = hash_bytes(&bytes);
                let same = ov.pixels.as_ref().is_some_and(|old| old.hash == hash);
                if !same {
                    write_atomic(&p.dir.join(PATCH_FILE), &bytes)?;
                    ov.pixels = Some(PixelPatch {
                        file: PATCH_FILE.into(),
                        hash,
                        pixels: p.pixels,
                        by: Provenance {
                            who: who.map(str::to_string),
                            why: why.map(str::to_string),
                            when: Some(when.clone()),
                            source: source_note.map(str::to_string),
                        },
                    });
                }
            }
            if ov != before {
                ov.write(&p.dir).map_err(|e| PackError::Usage(e.to_string()))?;
                changed += 1;
            }
        }
        Ok(changed)
    };
    report.items_changed =
        crate::lock::with_manifest_lock(work.root(), write).map_err(PackError::Usage)??;
    report.pixels = checked.iter().map(|p| p.pixels).sum();
    Ok(report)
}

/// Decodes an edited mask by its colours into curate's values at the working size.
fn unpaint(
    path: &Path,
    colors: &BTreeMap<[u8; 3], u8>,
    w: u32,
    h: u32,
    config: &Config,
    states: &ItemStates,
) -> Result<Vec<u8>, PackError> {
    let key = states.record.key().as_path();
    let img = image::open(path)
        .map_err(|e| PackError::Usage(format!("{}: {e}", path.display())))?
        .to_rgb8();
    let (iw, ih) = img.dimensions();
    let mut values = Vec::with_capacity((iw * ih) as usize);
    let mut cache: Option<([u8; 3], u8)> = None;
    for (i, p) in img.pixels().enumerate() {
        let c = p.0;
        let v = match cache {
            Some((cc, v)) if cc == c => v,
            _ => {
                let Some(&v) = colors.get(&c) else {
                    return Err(PackError::Usage(format!(
                        "{}: pixel ({}, {}) has the colour {},{},{}, which labelmap.txt does not \
                         declare (an antialiased brush? paint with the label colours only)",
                        path.display(),
                        i as u32 % iw,
                        i as u32 / iw,
                        c[0],
                        c[1],
                        c[2]
                    )));
                };
                cache = Some((c, v));
                v
            }
        };
        values.push(v);
    }
    if (iw, ih) == (w, h) {
        return Ok(values);
    }
    // `export.original_size`: the pack's masks have the source's size; the overrides live
    // at the working size (nearest neighbour on centres, as the export resizes).
    let (sw, sh) = crate::imageio::oriented_dimensions(&states.record.rgb)
        .map_err(|source| PackError::Image { item: key.clone(), source })?;
    if config.export.original_size && (iw, ih) == (sw, sh) {
        return Ok(projection::resize_nearest(&values, iw, ih, w, h));
    }
    Err(PackError::Usage(format!(
        "{}: {iw}×{ih}, but {key}'s labels are {w}×{h}{}; import the masks at the size curate \
         packed them",
        path.display(),
        if config.export.original_size {
            format!(" (or {sw}×{sh}, the source's)")
        } else {
            String::new()
        }
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_class_has_its_own_colour_and_none_is_the_background() {
        let vocab = Vocabulary::builtin();
        let text = labelmap(&vocab).unwrap();
        assert_eq!(text.lines().nth(1), Some("background:0,0,0::"));
        assert_eq!(text.lines().count(), 2 + vocab.len());
        // Painting then reading back by colour gives the same values (255 included).
        let path = std::env::temp_dir().join(format!("curate-voc-{}.txt", std::process::id()));
        std::fs::write(&path, &text).unwrap();
        let colors = parse_labelmap(&path, &vocab).unwrap();
        std::fs::remove_file(&path).unwrap();
        let sem: Vec<u8> = (0..vocab.len() as u8).chain([255]).collect();
        let rgb = paint(&sem);
        let back: Vec<u8> = rgb.chunks(3).map(|c| colors[&[c[0], c[1], c[2]]]).collect();
        assert_eq!(back, sem);
    }

    #[test]
    fn a_label_map_datumaro_would_refuse_is_refused_with_its_line() {
        let vocab = Vocabulary::builtin();
        let path = std::env::temp_dir().join(format!("curate-voc-bad-{}.txt", std::process::id()));
        std::fs::write(&path, "# x\nbackground:0,0,0::\nwall:1,2,3:\n").unwrap();
        let e = parse_labelmap(&path, &vocab).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("expected 4"), "{e}");
        std::fs::write(&path, "background:0,0,0::\nunicorn:1,2,3::\n").unwrap();
        let e = parse_labelmap(&path, &vocab).unwrap_err().to_string();
        assert!(e.contains("`unicorn` is not a class"), "{e}");
        std::fs::remove_file(&path).unwrap();
    }
}
