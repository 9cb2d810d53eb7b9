//! Shared verdicts (`verify.share_across_views`): a mask `verify` did not ask about takes the
//! verdict of the other panorama's mask it is the same object as (`verify/shared.json`),
//! followed along the chain when that mask took one too. Applied to every panorama's verified
//! map before the votes, so consensus starts from, and votes with, fully verified maps.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::artifacts::ItemView;
use crate::stages::matching::core::compose;
use crate::stages::sam3::{MASKS, decode_masks};
use crate::stages::verify::{SHARED, SharedFile, SharedMask, VERDICTS};
use crate::stages::{Sibling, StageError};

/// What a shared mask became.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SharedOutcome {
    /// The other mask was kept with this label.
    Kept,
    /// The other mask was kept with another class (`on_incorrect = "relabel"`).
    Relabelled,
    /// The other mask was removed.
    Removed,
    /// The other mask's verdict cannot be found (its panorama's verify is not readable):
    /// the label stays.
    Unresolved,
    /// A curator decided this mask (`curate review`): the decision stays.
    Curated,
}

/// One shared mask in `consensus.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SharedEntry {
    /// The mask id.
    pub mask: u32,
    /// The panorama whose verdict it took, and that panorama's mask (the end of the chain).
    pub from_image: String,
    /// See `from_image`.
    pub from_mask: u32,
    /// What it became.
    pub outcome: SharedOutcome,
    /// Its class after (`None`: removed).
    pub label: Option<u32>,
}

/// The end of a mask's chain of shared verdicts: the panorama and mask that was asked, what
/// its verdict made of it and its class after.
fn follow(scene: &Path, first: &SharedMask) -> (String, u32, SharedOutcome, Option<u32>) {
    let (mut image, mut mask) = (first.from_image.clone(), first.from_mask);
    // A chain only goes to larger views of the object (a strict order), so it ends; the bound
    // is a guard.
    for _ in 0..4096 {
        let s = Sibling { name: image.clone(), dir: scene.join(&image) };
        if let Ok(verdicts) = VERDICTS.read(&s)
            && let Some(v) = verdicts.iter().find(|v| v.mask == mask)
        {
            let label = v.relabel.as_ref().and_then(|r| r.label_id).unwrap_or(v.label_id);
            let (outcome, label) = if v.removed {
                (SharedOutcome::Removed, None)
            } else if label != first.label_id {
                (SharedOutcome::Relabelled, Some(label))
            } else {
                (SharedOutcome::Kept, Some(label))
            };
            return (image, mask, outcome, label);
        }
        match SHARED.read(&s).ok().and_then(|sh| sh.masks.into_iter().find(|m| m.mask == mask)) {
            Some(next) => (image, mask) = (next.from_image, next.from_mask),
            None => break,
        }
    }
    (image, mask, SharedOutcome::Unresolved, Some(first.label_id))
}

/// A panorama's verified maps (`sem`, `inst`) with its shared verdicts applied, recomposed from
/// the labels `verify` recorded, and what each shared mask became.
pub(super) fn apply(
    view: &dyn ItemView,
    sem: projection::Gray8,
    inst: Vec<u16>,
) -> Result<(projection::Gray8, Vec<u16>, Vec<SharedEntry>), StageError> {
    let SharedFile { mut labels, masks: shared } = SHARED.read(view)?;
    if shared.is_empty() {
        return Ok((sem, inst, Vec::new()));
    }
    let (w, h) = (sem.width(), sem.height());
    let scene = view.item_dir().parent().unwrap_or(Path::new("."));
    let records = MASKS.read(view)?;
    let masks = decode_masks(&records)?;
    if labels.len() != masks.len() {
        return Err(StageError::item(format!(
            "verify/shared.json has {} labels for {} masks: rerun `curate run --from verify`",
            labels.len(),
            masks.len()
        )));
    }
    let curated = super::curated_masks(view.item_dir())?;
    let mut entries = Vec::with_capacity(shared.len());
    for m in &shared {
        let k = records.iter().position(|r| r.id == m.mask);
        let (from_image, from_mask, outcome, label) = if curated.contains(&m.mask) {
            let label = k.and_then(|k| labels[k]);
            (m.from_image.clone(), m.from_mask, SharedOutcome::Curated, label)
        } else {
            follow(scene, m)
        };
        if let Some(k) = k {
            labels[k] = label;
        }
        entries.push(SharedEntry { mask: m.mask, from_image, from_mask, outcome, label });
    }
    let refs: Vec<_> = masks.iter().collect();
    let (class_map, inst_map) = compose(&refs, &labels, w, h);
    let sem = projection::Gray8::from_raw(w, h, class_map)
        .map_err(|e| StageError::item_from("the verified label map with shared verdicts", e))?;
    Ok((sem, inst_map, entries))
}
