//! A curator's decisions over the verifier: remove a mask, restore one the verifier
//! removed, give a mask another class, or repaint pixels. `curate review apply|import`
//! appends them to `OUT/overrides.jsonl` (the log: who, when, why) and writes each item's
//! effective overrides (the last decision per mask) to `work/<item>/overrides.json`, which
//! the `verify` and `export` stages read and fingerprint: a run re-exports exactly the items
//! whose overrides changed, and an override wins over the verifier on every rerun.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::store::{StoreError, hash_bytes, write_atomic};

/// What a decision does to a mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    /// Drop the mask from the labels, whatever the verifier said.
    Remove,
    /// Keep the mask with its matched label, although the verifier removed it.
    Restore,
    /// Keep the mask with another class (an unlabelled mask gets one).
    Relabel,
}

/// One decision, as the log keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Override {
    /// `dataset/scene/image`.
    pub item: String,
    /// Mask id in `masks.json`.
    pub mask: u32,
    /// What to do.
    pub action: Action,
    /// The class, for `relabel`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// Its id in the vocabulary.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_id: Option<u32>,
    /// Who, why, when, from where.
    #[serde(flatten)]
    pub by: Provenance,
}

/// Who made a decision, why, when and where it came from: the log keeps it; it never joins
/// a fingerprint.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// Who decided.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub who: Option<String>,
    /// Why.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
    /// When (ISO 8601).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub when: Option<String>,
    /// Where it came from (the decisions file, the annotation import).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

/// Pixels a curator repainted in an annotation tool (`review import --format voc`): the
/// file holds the new class per pixel, 254 where the exported label stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PixelPatch {
    /// The patch, relative to the item directory (`overrides/pixels.png`).
    pub file: String,
    /// Content hash of the patch (it joins the fingerprint).
    pub hash: String,
    /// Pixels it changes.
    pub pixels: u64,
    /// Who, why, when (the import), from where (the folder).
    #[serde(flatten)]
    pub by: Provenance,
}

/// Value of a patch pixel that leaves the label as it is.
pub const KEEP: u8 = 254;

/// An item's effective overrides (`work/<item>/overrides.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ItemOverrides {
    /// The last decision per mask.
    pub masks: BTreeMap<u32, Override>,
    /// Repainted pixels, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixels: Option<PixelPatch>,
}

/// File name of an item's effective overrides.
pub const ITEM_FILE: &str = "overrides.json";

/// Why overrides could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum OverrideError {
    /// The file does not parse.
    #[error("{path}: {source}; fix or remove it and run `curate review apply` again")]
    Parse {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
    /// Reading or writing.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl ItemOverrides {
    /// Reads an item's overrides; `None` when it has none.
    pub fn read(item_dir: &Path) -> Result<Option<Self>, OverrideError> {
        let path = item_dir.join(ITEM_FILE);
        match std::fs::read(&path) {
            Ok(b) => serde_json::from_slice(&b)
                .map(Some)
                .map_err(|source| OverrideError::Parse { path, source }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(StoreError { action: "reading", path, source: e }.into()),
        }
    }

    /// Writes them (nothing when unchanged).
    pub fn write(&self, item_dir: &Path) -> Result<(), OverrideError> {
        let path = item_dir.join(ITEM_FILE);
        let mut b = serde_json::to_vec_pretty(self)
            .map_err(|source| OverrideError::Parse { path: path.clone(), source })?;
        b.push(b'\n');
        write_atomic(&path, &b)?;
        Ok(())
    }

    /// The fingerprint input of an item's overrides: what decides the labels (the actions,
    /// classes and the patch), not who or when.
    pub fn fingerprint(&self) -> String {
        let what: Vec<(u32, Action, Option<u32>)> =
            self.masks.values().map(|o| (o.mask, o.action, o.label_id)).collect();
        let patch = self.pixels.as_ref().map(|p| p.hash.clone());
        hash_bytes(serde_json::json!([what, patch]).to_string().as_bytes())
    }

    /// Applies the mask decisions to `labels` (per mask, in `ids` order: the class it keeps,
    /// or `None` when dropped); `matched` holds each mask's matched class (for `restore`).
    pub fn apply(&self, ids: &[u32], matched: &[Option<u32>], labels: &mut [Option<u32>]) {
        for (k, id) in ids.iter().enumerate() {
            let Some(o) = self.masks.get(id) else { continue };
            labels[k] = match o.action {
                Action::Remove => None,
                Action::Restore => matched[k],
                Action::Relabel => o.label_id,
            };
        }
    }

    /// Applies the pixel patch, when there is one, to a label map of the working size.
    pub fn apply_pixels(
        &self,
        item_dir: &Path,
        labels: &mut [u8],
        w: u32,
        h: u32,
    ) -> Result<(), String> {
        let Some(p) = &self.pixels else { return Ok(()) };
        let path = item_dir.join(&p.file);
        let patch = crate::imageio::decode_gray(&path, w, h).map_err(|e| e.to_string())?;
        for (l, &v) in labels.iter_mut().zip(patch.as_raw()) {
            if v != KEEP {
                *l = v;
            }
        }
        Ok(())
    }
}

/// Appends `decisions` to the log `OUT/overrides.jsonl`.
pub fn append_log(out: &Path, decisions: &[Override]) -> Result<(), OverrideError> {
    let path = out.join("overrides.jsonl");
    let mut text = std::fs::read_to_string(&path).unwrap_or_default();
    if !text.is_empty() && !text.ends_with('\n') {
        text.push('\n');
    }
    for d in decisions {
        let line = serde_json::to_string(d)
            .map_err(|source| OverrideError::Parse { path: path.clone(), source })?;
        text.push_str(&line);
        text.push('\n');
    }
    write_atomic(&path, text.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn o(mask: u32, action: Action, label_id: Option<u32>) -> Override {
        Override {
            item: "d/s/i".into(),
            mask,
            action,
            label: None,
            label_id,
            by: Provenance { who: Some("ann".into()), ..Default::default() },
        }
    }

    #[test]
    fn decisions_win_over_the_verifier_and_only_what_decides_is_fingerprinted() {
        let mut ov = ItemOverrides::default();
        ov.masks.insert(1, o(1, Action::Remove, None));
        ov.masks.insert(2, o(2, Action::Restore, None));
        ov.masks.insert(3, o(3, Action::Relabel, Some(7)));
        let ids = [0, 1, 2, 3];
        let matched = [Some(4), Some(5), Some(6), None];
        // The verifier kept 0 and 1, removed 2, and 3 had no class.
        let mut labels = [Some(4), Some(5), None, None];
        ov.apply(&ids, &matched, &mut labels);
        assert_eq!(labels, [Some(4), None, Some(6), Some(7)]);
        let fp = ov.fingerprint();
        let mut other = ov.clone();
        other.masks.get_mut(&1).unwrap().by.who = Some("bob".into());
        assert_eq!(other.fingerprint(), fp, "who decided does not change the labels");
        other.masks.get_mut(&3).unwrap().label_id = Some(8);
        assert_ne!(other.fingerprint(), fp);
    }
}
