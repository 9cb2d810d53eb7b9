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

use super::import::ImportBy;
use super::split::Split;
use super::{Item, PackError, Written};
use crate::config::Config;
use crate::freshness::ItemStates;
use crate::stages::export::class_color;
use crate::store::write_atomic;
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;

/// The label CVAT reads as "no annotation"; curate's 255 (ignore) is painted in its colour.
pub const BACKGROUND: &str = "background";
/// Its colour.
pub const BACKGROUND_RGB: [u8; 3] = [0, 0, 0];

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

/// `labelmap.txt`, `ImageSets/Segmentation/{train,val}.txt` (one image id per line),
/// `cvat-labels.json` and the CVAT task archive.
pub(super) fn write_index(
    dir: &Path,
    items: &[Item],
    written: &[Written],
    vocab: &Vocabulary,
) -> Result<(), PackError> {
    let labelmap = labelmap(vocab)?;
    write_atomic(&dir.join("labelmap.txt"), labelmap.as_bytes())?;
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
    write_atomic(&dir.join(CVAT_ARCHIVE), &cvat_archive(dir, items, written, &labelmap)?)?;
    Ok(())
}

/// The annotation archive for a CVAT task made from `JPEGImages/`.
pub const CVAT_ARCHIVE: &str = "cvat-annotations.zip";

/// The CVAT task archive: what CVAT's "Segmentation mask 1.1" importer reads
/// (`cvat/apps/dataset_manager/formats/mask.py` @ 0097fd1: the zip extracted, then
/// Datumaro's `voc` format): `labelmap.txt`, `ImageSets/Segmentation/default.txt` (every
/// item, in CVAT's one `default` subset), `SegmentationClass/<name>.png` and
/// `SegmentationObject/<name>.png`. With the object masks, Datumaro's VOC extractor
/// (cvat-ai/datumaro @ 8970bb7, `VocSegmentationExtractor._load_annotations`) makes one
/// mask per instance (object colour ≠ black) with the class of its pixels and skips
/// instance 0, so the unlabelled pixels become no annotation rather than a `background`
/// mask. CVAT matches each item to the task's frame of the same name without extension
/// (`bindings.py` @ 000d8ff, `match_dm_item`).
fn cvat_archive(
    dir: &Path,
    items: &[Item],
    written: &[Written],
    labelmap: &str,
) -> Result<Vec<u8>, PackError> {
    let mut entries = vec![("labelmap.txt".to_string(), labelmap.as_bytes().to_vec())];
    let list: String = items.iter().map(|i| format!("{}\n", i.name)).collect();
    entries.push(("ImageSets/Segmentation/default.txt".into(), list.into_bytes()));
    for item in items {
        let rel = format!("SegmentationClass/{}.png", item.name);
        let path = dir.join(&rel);
        let bytes = std::fs::read(&path).map_err(super::io_err("reading", &path))?;
        entries.push((rel, bytes));
    }
    for (item, w) in items.iter().zip(written) {
        let Some(png) = &w.cvat_object else { continue };
        entries.push((format!("SegmentationObject/{}.png", item.name), png.clone()));
    }
    super::zip::stored_zip(&entries).map_err(|e| PackError::Usage(format!("{CVAT_ARCHIVE}: {e}")))
}

/// Colour `i` of the PASCAL VOC colour map (index 0 black), which Datumaro's VOC format
/// uses for `SegmentationObject/` (`VocInstColormap = generate_colormap(256)`): bit `c` of
/// each 3-bit group of `i`, from the lowest group, fills channel `c` from the top bit down.
pub fn voc_color(i: u8) -> [u8; 3] {
    let mut c = [0u8; 3];
    let mut idx = i;
    for j in (0..8).rev() {
        for (ch, v) in c.iter_mut().enumerate() {
            *v |= ((idx >> ch) & 1) << j;
        }
        idx >>= 3;
    }
    c
}

/// The object mask of `SegmentationObject/`: one instance per (instance, class) pair of
/// the labelled pixels, numbered from 1 in the order they first appear (row-major), painted
/// with [`voc_color`]; unlabelled pixels are instance 0 (black). The VOC colour map has 255
/// instance colours: an item with more instances gets one per class instead. Returns the
/// RGB pixels and whether it fell back to classes.
pub fn object_map(sem: &[u8], inst: &[u16]) -> (Vec<u8>, bool) {
    let number = |key: &dyn Fn(usize) -> (u16, u8)| -> Option<Vec<u8>> {
        let mut ids: BTreeMap<(u16, u8), u8> = BTreeMap::new();
        let mut out = Vec::with_capacity(sem.len());
        for (i, &s) in sem.iter().enumerate() {
            if s == 255 {
                out.push(0);
                continue;
            }
            let next = ids.len() + 1;
            let id = match ids.get(&key(i)) {
                Some(&id) => id,
                None => {
                    let id = u8::try_from(next).ok()?;
                    ids.insert(key(i), id);
                    id
                }
            };
            out.push(id);
        }
        Some(out)
    };
    let (ids, by_class) = match number(&|i| (inst[i], sem[i])) {
        Some(ids) => (ids, false),
        None => match number(&|i| (0, sem[i])) {
            Some(ids) => (ids, true),
            // More than 254 classes in one panorama: no vocabulary curate ships has them.
            None => (vec![0; sem.len()], true),
        },
    };
    let mut lut = [[0u8; 3]; 256];
    for (i, c) in lut.iter_mut().enumerate() {
        *c = voc_color(i as u8);
    }
    (ids.iter().flat_map(|&v| lut[v as usize]).collect(), by_class)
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

pub use super::import::Imported;

/// Reads the corrected masks of a VOC folder `voc` (a `curate pack --format voc` edited in
/// CVAT and exported again as "Segmentation mask 1.1", or the same files edited by any
/// tool) and records, per item, the pixels that differ from the labels curate exported as a
/// pixel override. Everything is checked before anything is written.
pub fn import(
    work: &WorkDir,
    config: &Config,
    voc: &Path,
    by: &ImportBy<'_>,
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
    super::import::import_maps(
        work,
        config,
        files.into_iter().collect(),
        |_, _| None,
        |path, states| unpaint(path, &colors, config, states),
        by,
    )
}

/// Decodes an edited mask by its colours into curate's values at the working size.
fn unpaint(
    path: &Path,
    colors: &BTreeMap<[u8; 3], u8>,
    config: &Config,
    states: &ItemStates,
) -> Result<Vec<u8>, PackError> {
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
    super::import::to_working(values, (iw, ih), config, states, &path.display().to_string())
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
    fn the_voc_colour_map_is_pascals() {
        // The first entries of the PASCAL VOC palette.
        assert_eq!(voc_color(0), [0, 0, 0]);
        assert_eq!(voc_color(1), [128, 0, 0]);
        assert_eq!(voc_color(2), [0, 128, 0]);
        assert_eq!(voc_color(3), [128, 128, 0]);
        assert_eq!(voc_color(15), [192, 128, 128]);
        let all: std::collections::BTreeSet<[u8; 3]> = (0..=255).map(voc_color).collect();
        assert_eq!(all.len(), 256);
    }

    #[test]
    fn objects_are_numbered_by_first_appearance_and_fall_back_to_classes() {
        let sem = [255, 3, 3, 7, 3];
        let inst = [0, 5, 5, 5, 9];
        let (rgb, by_class) = object_map(&sem, &inst);
        assert!(!by_class);
        let ids: Vec<[u8; 3]> = rgb.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        assert_eq!(ids, [voc_color(0), voc_color(1), voc_color(1), voc_color(2), voc_color(3)]);
        // 300 instances of two classes: one object per class.
        let sem: Vec<u8> = (0..300).map(|i| (i % 2) as u8).collect();
        let inst: Vec<u16> = (0..300).collect();
        let (rgb, by_class) = object_map(&sem, &inst);
        assert!(by_class);
        assert_eq!(&rgb[..6], [voc_color(1), voc_color(2)].concat());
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
