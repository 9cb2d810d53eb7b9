//! The verifier's statistics: each verdict judged against the ground truth's majority class
//! inside its mask.

use std::collections::BTreeMap;

use serde::Serialize;

use super::EvalError;
use super::gt::ClassSpace;

use crate::freshness::ItemStates;

/// Verifier quality (paper Table "ablation_curation").
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct VerifierStats {
    /// Labelled masks whose label differs from the ground-truth majority class inside them.
    pub mislabeled: u64,
    /// Of those, removed by the verifier.
    pub wrong_removed: u64,
    /// Labelled masks whose label is right.
    pub correct: u64,
    /// Of those, removed by the verifier.
    pub correct_removed: u64,
    /// wrong_removed / mislabeled.
    pub wrong_removed_fraction: Option<f64>,
    /// correct_removed / correct.
    pub correct_removed_fraction: Option<f64>,
    /// Masks that took another class from the class question (`verify.on_incorrect =
    /// "relabel"`, `verify.label_unlabelled`) whose new class is the ground truth's.
    pub relabelled_right: u64,
    /// Those whose new class is not.
    pub relabelled_wrong: u64,
    /// Masks without a right label after `match` (mislabelled or unlabelled) that carry the
    /// right one after `verify`.
    pub recovered: u64,
    /// Masks judged Incorrect that the class question kept under their own label.
    pub reconfirmed: u64,
    /// Of those, the ones whose label is right (a judge's error undone).
    pub reconfirmed_right: u64,
}

impl VerifierStats {
    /// Adds one item's verdicts (and its class answers for unlabelled masks), where `gt` is
    /// its decoded ground truth, `w` pixels wide.
    pub(super) fn add_item(
        &mut self,
        item: &ItemStates,
        gt: &[u8],
        w: u32,
        space: &ClassSpace,
    ) -> Result<(), EvalError> {
        let key = item.record.key();
        let n = space.classes.len();
        let verdicts = crate::stages::verify::VERDICTS.read(item)?;
        let masks = crate::stages::sam3::MASKS.read(item)?;
        let by_id: BTreeMap<u32, &crate::stages::sam3::MaskRecord> =
            masks.iter().map(|m| (m.id, m)).collect();
        // The ground truth's majority class inside a mask, if it has ground truth.
        let majority_of = |id: u32| -> Result<Option<u8>, EvalError> {
            let Some(m) = by_id.get(&id) else { return Ok(None) };
            let bits = m.decode().map_err(|detail| {
                EvalError::Usage(format!("{key}: masks.json mask {id}: {detail}"))
            })?;
            let mut hist = vec![0u64; n];
            for (x, y) in bits.pixels() {
                let g = gt[(y * w + x) as usize];
                if g != 255 {
                    hist[g as usize] += 1;
                }
            }
            let best = hist.iter().enumerate().max_by_key(|(i, c)| (**c, std::cmp::Reverse(*i)));
            Ok(best.filter(|(_, c)| **c > 0).map(|(g, _)| g as u8))
        };
        let maps_to = |label: u32| space.from_vocab.get(label as usize).copied().flatten();
        for v in &verdicts {
            let Some(majority) = majority_of(v.mask)? else { continue };
            let right = maps_to(v.label_id) == Some(majority);
            if right {
                self.correct += 1;
                self.correct_removed += u64::from(v.removed);
            } else {
                self.mislabeled += 1;
                self.wrong_removed += u64::from(v.removed);
            }
            let new = v.relabel.as_ref().and_then(|r| r.label_id);
            if new == Some(v.label_id) {
                self.reconfirmed += 1;
                self.reconfirmed_right += u64::from(right);
            } else if let Some(new) = new {
                let now_right = maps_to(new) == Some(majority);
                self.relabelled_right += u64::from(now_right);
                self.relabelled_wrong += u64::from(!now_right);
                self.recovered += u64::from(now_right && !right);
            }
        }
        if crate::stages::verify::LABELLED.path(&item.dir).is_file() {
            for l in crate::stages::verify::LABELLED.read(item)? {
                let Some(new) = l.answer.label_id else { continue };
                let Some(majority) = majority_of(l.mask)? else { continue };
                let now_right = maps_to(new) == Some(majority);
                self.relabelled_right += u64::from(now_right);
                self.relabelled_wrong += u64::from(!now_right);
                self.recovered += u64::from(now_right);
            }
        }
        Ok(())
    }
}
