//! Ground-truth decoding into a dataset's class space, and the mapping from the ScanNet++
//! vocabulary into it (`configs/eval/*.toml`, embedded in the binary).

use std::collections::BTreeMap;
use std::path::Path;

use super::EvalError;
use crate::datasets::Record;
use crate::vocab::Vocabulary;

const STANFORD: &str = include_str!("../../../configs/eval/stanford2d3d.toml");
const STANFORD_LABELS: &str =
    include_str!("../../../configs/eval/stanford2d3d_semantic_labels.json");
const MATTERPORT: &str = include_str!("../../../configs/eval/matterport3d.toml");
const MPCAT40: &str = include_str!("../../../configs/eval/mpcat40_to_360fv.csv");
const TOF360: &str = include_str!("../../../configs/eval/tof360.toml");

/// A dataset's classes, how predictions map into them, and how its labels decode.
#[derive(Debug, Clone)]
pub struct ClassSpace {
    /// Name.
    pub name: String,
    /// Classes in index order.
    pub classes: Vec<String>,
    /// Per vocabulary id: the dataset class it counts as.
    pub from_vocab: Vec<Option<u8>>,
    /// Named subsets.
    pub subsets: BTreeMap<String, Vec<String>>,
    /// Stanford2D3D: label-table index → class.
    stanford: Vec<Option<u8>>,
    /// mpcat40 index → class.
    mpcat40: Vec<Option<u8>>,
    /// Plain-folder GT: label value → class.
    folder: Vec<Option<u8>>,
}

#[derive(serde::Deserialize)]
struct MappingFile {
    classes: Vec<String>,
    #[serde(default)]
    map: BTreeMap<String, Vec<String>>,
    #[serde(default)]
    subsets: BTreeMap<String, Vec<String>>,
}

impl ClassSpace {
    /// The class space named `dataset` (or a mapping file path).
    pub fn load(
        dataset: &str,
        vocab: &Vocabulary,
        gt_classes: Option<&Path>,
    ) -> Result<Self, EvalError> {
        let folder_table = |space: &mut ClassSpace| -> Result<(), EvalError> {
            if let Some(p) = gt_classes {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| EvalError::Usage(format!("--gt-classes {}: {e}", p.display())))?;
                space.folder = text
                    .lines()
                    .map(|l| {
                        let l = l.trim();
                        if l.is_empty() || l == "<void>" {
                            None
                        } else {
                            space.classes.iter().position(|c| c == l).map(|i| i as u8)
                        }
                    })
                    .collect();
            }
            Ok(())
        };
        if dataset == "synth" || dataset == "scannetpp" {
            let mut s = ClassSpace {
                name: dataset.into(),
                classes: vocab.names().to_vec(),
                from_vocab: (0..vocab.len()).map(|i| Some(i as u8)).collect(),
                subsets: BTreeMap::new(),
                stanford: Vec::new(),
                mpcat40: Vec::new(),
                folder: Vec::new(),
            };
            folder_table(&mut s)?;
            return Ok(s);
        }
        let text = match dataset {
            "stanford2d3d" => STANFORD.to_string(),
            "matterport3d" => MATTERPORT.to_string(),
            "tof360" => TOF360.to_string(),
            path => std::fs::read_to_string(path).map_err(|e| {
                EvalError::Usage(format!(
                    "--dataset {path}: not a known class space (synth, stanford2d3d, matterport3d, tof360) nor a readable mapping file: {e}"
                ))
            })?,
        };
        let m: MappingFile = toml::from_str(&text)
            .map_err(|e| EvalError::Usage(format!("--dataset {dataset}: {e}")))?;
        if m.classes.len() > 254 {
            return Err(EvalError::Usage(format!("--dataset {dataset}: more than 254 classes")));
        }
        let mut from_vocab = vec![None; vocab.len()];
        for (ci, c) in m.classes.iter().enumerate() {
            for name in m.map.get(c).into_iter().flatten() {
                let vid = vocab.id(name).ok_or_else(|| {
                    EvalError::Usage(format!(
                        "--dataset {dataset}: `{name}` (under {c}) is not in the vocabulary"
                    ))
                })?;
                from_vocab[vid].get_or_insert(ci as u8);
            }
        }
        let mut space = ClassSpace {
            name: dataset.into(),
            classes: m.classes.clone(),
            from_vocab,
            subsets: m.subsets,
            stanford: Vec::new(),
            mpcat40: Vec::new(),
            folder: Vec::new(),
        };
        if dataset == "stanford2d3d" {
            let labels: Vec<String> = serde_json::from_str(STANFORD_LABELS)
                .map_err(|e| EvalError::Usage(format!("stanford2d3d label table: {e}")))?;
            space.stanford = labels.iter().map(|l| stanford_class(l, &space.classes)).collect();
        }
        if dataset == "matterport3d" {
            space.mpcat40 = vec![None; 42];
            for line in MPCAT40.lines().skip(1) {
                let f: Vec<&str> = line.split(',').collect();
                if f.len() == 3
                    && let Ok(i) = f[0].parse::<usize>()
                    && i < 42
                {
                    space.mpcat40[i] =
                        space.classes.iter().position(|c| c == f[2].trim()).map(|x| x as u8);
                }
            }
        }
        folder_table(&mut space)?;
        Ok(space)
    }
}

/// Class of a Stanford2D3D instance string `class_instance_room_n_area` (`<UNK>` → none).
pub fn stanford_class(label: &str, classes: &[String]) -> Option<u8> {
    let class = label.split('_').next()?;
    classes.iter().position(|c| c == class).map(|i| i as u8)
}

/// Decodes a record's ground truth into `space` at `w × h` (nearest neighbour), 255 = void.
pub fn decode_gt(record: &Record, space: &ClassSpace, w: u32, h: u32) -> Result<Vec<u8>, String> {
    let path = record.gt_label.as_ref().ok_or("no ground truth")?;
    let img = image::open(path).map_err(|e| format!("decoding {}: {e}", path.display()))?;
    let (sw, sh) = (img.width(), img.height());
    let codec = record.gt_codec.as_deref().unwrap_or("");
    let labels: Vec<u8> = match codec {
        "synth" => {
            let g = img.into_luma8();
            g.as_raw()
                .iter()
                .map(|&v| {
                    if (v as usize) < space.from_vocab.len() {
                        space.from_vocab[v as usize].unwrap_or(255)
                    } else {
                        255
                    }
                })
                .collect()
        }
        "stanford2d3d" => {
            if space.stanford.is_empty() {
                return Err("Stanford2D3D labels need --dataset stanford2d3d".into());
            }
            let rgb = img.into_rgb8();
            rgb.pixels()
                .map(|p| {
                    let idx = (p[0] as usize) << 16 | (p[1] as usize) << 8 | p[2] as usize;
                    space.stanford.get(idx).copied().flatten().unwrap_or(255)
                })
                .collect()
        }
        "mpcat40" => {
            if space.mpcat40.is_empty() {
                return Err("Matterport3D labels need --dataset matterport3d".into());
            }
            let mut out: Vec<u8> = img
                .into_luma8()
                .as_raw()
                .iter()
                .map(|&v| space.mpcat40.get(v as usize).copied().flatten().unwrap_or(255))
                .collect();
            // 360BEV's mask_black: pixels whose RGB is black carry no label.
            if let Ok(rgb) = image::open(&record.rgb) {
                let rgb = rgb.into_rgb8();
                if rgb.dimensions() == (sw, sh) {
                    for (o, p) in out.iter_mut().zip(rgb.pixels()) {
                        if p.0 == [0, 0, 0] {
                            *o = 255;
                        }
                    }
                }
            }
            out
        }
        "folder" => {
            if space.folder.is_empty() {
                return Err("a plain-folder ground truth needs --gt-classes FILE (one class name per label value)".into());
            }
            img.into_luma8()
                .as_raw()
                .iter()
                .map(|&v| space.folder.get(v as usize).copied().flatten().unwrap_or(255))
                .collect()
        }
        other => {
            return Err(format!("ground-truth encoding `{other}` is not supported for evaluation"));
        }
    };
    Ok(if (sw, sh) == (w, h) { labels } else { projection::resize_nearest(&labels, sw, sh, w, h) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_real_stanford_table_decodes_to_the_13_classes() {
        let s = ClassSpace::load("stanford2d3d", &Vocabulary::builtin(), None).unwrap();
        assert_eq!(s.stanford.len(), 9816);
        assert_eq!(s.stanford[0], None, "<UNK>");
        let labels: Vec<String> = serde_json::from_str(STANFORD_LABELS).unwrap();
        let chair = labels.iter().position(|l| l.starts_with("chair_")).unwrap();
        assert_eq!(s.classes[s.stanford[chair].unwrap() as usize], "chair");
        let decoded: std::collections::BTreeSet<u8> =
            s.stanford.iter().flatten().copied().collect();
        assert_eq!(decoded.len(), 13, "every class appears in the table");
        // Prediction mapping: ScanNet++ "office chair" counts as chair; "ceiling lamp" as nothing.
        let v = Vocabulary::builtin();
        assert_eq!(
            s.from_vocab[v.id("office chair").unwrap()],
            s.classes.iter().position(|c| c == "chair").map(|i| i as u8)
        );
        assert_eq!(s.from_vocab[v.id("ceiling lamp").unwrap()], None);
        assert_eq!(s.subsets["shared7"].len(), 7);
    }

    #[test]
    fn matterport_mapping_follows_360bev_quirks() {
        let s = ClassSpace::load("matterport3d", &Vocabulary::builtin(), None).unwrap();
        let name = |i: usize| s.mpcat40[i].map(|c| s.classes[c as usize].as_str());
        assert_eq!(name(0), None, "void");
        assert_eq!(name(1), Some("wall"));
        assert_eq!(name(41), Some("objects"), "unlabeled → objects");
        assert_eq!(name(24), Some("picture"), "column → picture");
        assert_eq!(s.classes.len(), 20);
    }
}
