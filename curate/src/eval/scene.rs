//! The multi-view figures of `curate eval` (docs/consensus.md, "Scoring in 3D"): where the
//! panoramas have depth and poses, every labelled pixel is lifted into its scene's world
//! frame and dropped into voxels of [`VOXEL_M`]; cross-view consistency is the share of the
//! voxels seen by two or more panoramas on which they all agree (each panorama's majority
//! label there, "unlabelled" included), and the 3D mIoU/mAcc score each voxel's majority
//! class over all panoramas against the ground truth's in the same voxel.

use std::collections::BTreeMap;

use serde::Serialize;

use super::gt::{ClassSpace, decode_gt};
use super::{ClassScore, EvalError, class_scores};
use crate::datasets::{Record, load_depth};
use crate::freshness::ItemStates;
use crate::stages::export::LabelSource;

/// The voxel edge of the 3D figures, metres (the paper's 0.1 m).
pub const VOXEL_M: f64 = 0.1;

/// The multi-view figures, as `--json` prints them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MultiView {
    /// Scenes with at least one panorama with depth and pose.
    pub scenes: usize,
    /// Panoramas lifted.
    pub panoramas: usize,
    /// Voxel edge, metres.
    pub voxel_m: f64,
    /// Voxels seen by two or more panoramas.
    pub voxels_multi_view: u64,
    /// Of those, the share on which every panorama's label agrees (each panorama's majority
    /// over its pixels in the voxel; "unlabelled" is a label, which disagrees with any class).
    pub consistency: Option<f64>,
    /// Mean IoU over voxels (classes with ground-truth voxels).
    pub miou_3d: f64,
    /// Mean accuracy over voxels.
    pub macc_3d: f64,
    /// Per class, over voxels.
    pub per_class_3d: BTreeMap<String, ClassScore>,
}

type Voxel = (i64, i64, i64);

/// What one scene's voxels hold: per voxel, per panorama the counts of its predicted
/// classes, and the ground truth's counts over all panoramas.
#[derive(Default)]
struct SceneVoxels {
    pred: BTreeMap<Voxel, BTreeMap<usize, BTreeMap<u8, u32>>>,
    gt: BTreeMap<Voxel, BTreeMap<u8, u32>>,
}

fn majority(counts: &BTreeMap<u8, u32>) -> Option<u8> {
    counts.iter().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0))).map(|(c, _)| *c)
}

/// Lifts every pixel with depth of one panorama: its prediction (`pred`, dataset classes, 255 = none) and ground truth at
/// `w × h` into `acc`; false when it has no usable depth and pose.
fn lift_view(
    record: &Record,
    view: usize,
    pred: &[u8],
    gt: &[u8],
    (w, h): (u32, u32),
    acc: &mut SceneVoxels,
) -> bool {
    let Ok(d) = load_depth(record) else { return false };
    let Ok(points) = d.world_points() else { return false };
    for (k, p) in points.iter().enumerate() {
        let Some(p) = p else { continue };
        let (lx, ly) = d.map_pixel(k as u32, w, h);
        let i = (ly * w + lx) as usize;
        let v = (
            (p[0] / VOXEL_M).floor() as i64,
            (p[1] / VOXEL_M).floor() as i64,
            (p[2] / VOXEL_M).floor() as i64,
        );
        if gt[i] != 255 {
            *acc.gt.entry(v).or_default().entry(gt[i]).or_default() += 1;
        }
        // Unlabelled (255) counts too: a view that leaves a voxel unlabelled disagrees with
        // one that labels it.
        *acc.pred.entry(v).or_default().entry(view).or_default().entry(pred[i]).or_default() += 1;
    }
    true
}

/// The multi-view figures of `stage` over `items` (those with fresh maps and ground truth);
/// `None` when no panorama has depth and pose.
pub(super) fn multi_view(
    items: &[&ItemStates],
    gt_by_key: &BTreeMap<crate::datasets::ItemKey, Record>,
    stage: LabelSource,
    space: &ClassSpace,
    selected: &[usize],
    (w, h): (u32, u32),
) -> Result<Option<MultiView>, EvalError> {
    let mut by_scene: BTreeMap<(String, String), Vec<&ItemStates>> = BTreeMap::new();
    for item in items {
        if item.record.geometry.is_some() {
            let k = item.record.key();
            by_scene.entry((k.dataset, k.scene)).or_default().push(item);
        }
    }
    let n = space.classes.len();
    let mut conf = vec![vec![0u64; n + 1]; n];
    let (mut scenes, mut panoramas, mut multi, mut agree) = (0, 0, 0u64, 0u64);
    for members in by_scene.values() {
        let mut acc = SceneVoxels::default();
        let mut lifted = 0;
        for (view, item) in members.iter().enumerate() {
            let key = item.record.key();
            let Some(gt_rec) = gt_by_key.get(&key) else { continue };
            let raw = stage.artifact().read(*item, w, h)?;
            let pred: Vec<u8> = raw
                .as_raw()
                .iter()
                .map(|&p| {
                    if p == 255 {
                        255
                    } else {
                        space.from_vocab.get(p as usize).copied().flatten().unwrap_or(255)
                    }
                })
                .collect();
            let gt = decode_gt(gt_rec, space, w, h)
                .map_err(|detail| EvalError::Gt { item: key.as_path(), detail })?;
            lifted += usize::from(lift_view(&item.record, view, &pred, &gt, (w, h), &mut acc));
        }
        if lifted == 0 {
            continue;
        }
        scenes += 1;
        panoramas += lifted;
        for views in acc.pred.values() {
            let labels: Vec<u8> = views.values().filter_map(majority).collect();
            if labels.len() >= 2 {
                multi += 1;
                agree += u64::from(labels.iter().all(|&l| l == labels[0]));
            }
        }
        for (v, g) in &acc.gt {
            let Some(g) = majority(g) else { continue };
            if !selected.contains(&(g as usize)) {
                continue;
            }
            let mut all: BTreeMap<u8, u32> = BTreeMap::new();
            for counts in acc.pred.get(v).into_iter().flat_map(|views| views.values()) {
                for (c, k) in counts.iter().filter(|(c, _)| **c != 255) {
                    *all.entry(*c).or_default() += k;
                }
            }
            let p = majority(&all).map_or(n, |c| c as usize);
            conf[g as usize][p.min(n)] += 1;
        }
    }
    if scenes == 0 {
        return Ok(None);
    }
    let (per_class_3d, ious, accs) = class_scores(&conf, selected, space);
    let mean = |v: &[f64]| if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 };
    Ok(Some(MultiView {
        scenes,
        panoramas,
        voxel_m: VOXEL_M,
        voxels_multi_view: multi,
        consistency: (multi > 0).then(|| agree as f64 / multi as f64),
        miou_3d: mean(&ious),
        macc_3d: mean(&accs),
        per_class_3d,
    }))
}
