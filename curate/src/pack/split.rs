//! The split rule: a whole scene goes to train or to validation, by a stable hash of
//! (dataset, scene) — the hash the shards use — so two panoramas of one room never sit on
//! both sides, and adding scenes never moves the others.

use crate::stablehash::stable_fraction;

/// One side of the split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training.
    Train,
    /// Validation.
    Val,
}

impl Split {
    /// Both, train first.
    pub const ALL: [Split; 2] = [Split::Train, Split::Val];

    /// `train` or `val` (`splits/<name>.txt`, `stats.json`).
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
        }
    }
}

/// The split of a scene: validation when the scene's hash fraction
/// ([`stable_fraction`] of `dataset`, `scene_id`) is below `val_fraction`.
pub fn split_of(dataset: &str, scene_id: &str, val_fraction: f64) -> Split {
    if stable_fraction(&[dataset, scene_id]) < val_fraction { Split::Val } else { Split::Train }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scene_has_one_side_and_the_fraction_is_about_right() {
        let scenes: Vec<String> = (0..2000).map(|i| format!("scene_{i:05}")).collect();
        let val = scenes.iter().filter(|s| split_of("realsee3d", s, 0.1) == Split::Val).count();
        assert!((150..250).contains(&val), "{val} of 2000 scenes in validation at 0.1");
        // Monotone in the fraction: a scene in validation at 0.1 stays there at 0.2.
        for s in &scenes {
            if split_of("realsee3d", s, 0.1) == Split::Val {
                assert_eq!(split_of("realsee3d", s, 0.2), Split::Val);
            }
        }
        assert!(scenes.iter().all(|s| split_of("realsee3d", s, 0.0) == Split::Train));
        assert!(scenes.iter().all(|s| split_of("realsee3d", s, 1.0) == Split::Val));
    }
}
