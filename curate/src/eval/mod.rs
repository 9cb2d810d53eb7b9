//! `curate eval`: 2D mIoU and mAcc of any stage's label map against ground truth, in the
//! dataset's class space, and the verifier's removal statistics (docs/curation.md, "`curate eval`").

pub mod gt;
mod scene;
mod verifier;

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use self::gt::{ClassSpace, decode_gt};
use crate::artifacts::ItemView;
use crate::config::Config;
use crate::datasets::{Record, discover};
use crate::freshness::ItemStates;
use crate::pipeline::plan;
use crate::stages::export::{LabelSource, label_source};
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;
pub use scene::MultiView;
pub use verifier::VerifierStats;

/// Options of `curate eval`.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Work directory.
    pub out: PathBuf,
    /// Ground-truth root.
    pub gt: PathBuf,
    /// Class space: `synth`, `stanford2d3d`, `matterport3d`, `tof360`, or a mapping file.
    pub dataset: String,
    /// `all` or a subset of the mapping (`shared7`, `shared9`).
    pub classes: String,
    /// `raw`, `matched`, `verified`, or `None` for the map the configuration exports.
    pub stage: Option<LabelSource>,
    /// Class table of a plain-folder ground truth.
    pub gt_classes: Option<PathBuf>,
    /// Vocabulary of the predictions.
    pub vocab: Vocabulary,
}

/// Per-class figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassScore {
    /// IoU in [0, 1]; null when the class has no ground-truth pixels.
    pub iou: Option<f64>,
    /// Accuracy (recall) in [0, 1]; null when no ground-truth pixels.
    pub acc: Option<f64>,
    /// Ground-truth pixels.
    pub gt_pixels: u64,
}

/// The result, as `--json` prints it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    /// Class space.
    pub dataset: String,
    /// Class subset.
    pub classes: String,
    /// Stage scored.
    pub stage: String,
    /// Images scored.
    pub images: usize,
    /// Mean IoU over classes with ground truth.
    pub miou: f64,
    /// Mean accuracy over classes with ground truth.
    pub macc: f64,
    /// Per class.
    pub per_class: BTreeMap<String, ClassScore>,
    /// Verifier statistics, when the verifier ran.
    pub verifier: Option<VerifierStats>,
    /// Cross-view consistency and the 3D figures, where panoramas have depth and poses.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub multi_view: Option<MultiView>,
    /// Items with ground truth whose scored stage is not fresh under the work directory's
    /// configuration (stale, failed or missing): left out of the figures.
    pub not_fresh: usize,
}

/// Why evaluation cannot run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The options do not fit the data (unknown class subset, no ground truth…).
    #[error("{0}")]
    Usage(String),
    /// The ground-truth folder.
    #[error("--gt: {0}")]
    Datasets(#[from] crate::datasets::DatasetError),
    /// The work directory's configuration.
    #[error(transparent)]
    Load(#[from] crate::stages::LoadError),
    /// An artifact of a fresh stage cannot be read.
    #[error(transparent)]
    Artifact(#[from] crate::artifacts::ArtifactError),
    /// A ground-truth file cannot be decoded.
    #[error("{item}: ground truth: {detail}")]
    Gt {
        /// `dataset/scene/image`.
        item: String,
        /// Why.
        detail: String,
    },
}

/// Runs the evaluation of the work directory `opts.out`, judged with `config` (its
/// effective configuration): only items whose scored stage is fresh count.
pub fn evaluate(opts: &EvalOptions, config: &Config) -> Result<EvalReport, EvalError> {
    let space = ClassSpace::load(&opts.dataset, &opts.vocab, opts.gt_classes.as_deref())?;
    let selected = selected_classes(&space, &opts.classes)?;
    let work = WorkDir::new(&opts.out);
    let stages = plan(config, &work)?;
    let items: Vec<ItemStates> = {
        use rayon::prelude::*;
        work.known_items()
            .into_par_iter()
            .map(|r| ItemStates::evaluate(&stages, &work, r))
            .collect()
    };
    if items.is_empty() {
        return Err(EvalError::Usage(format!("{} has no processed items", opts.out.display())));
    }
    let disc = discover(&opts.gt, None)?;
    let gt_by_key: BTreeMap<_, Record> =
        disc.records.into_iter().filter(|r| r.gt_label.is_some()).map(|r| (r.key(), r)).collect();
    if gt_by_key.is_empty() {
        return Err(EvalError::Usage(format!(
            "no ground-truth labels found under {}",
            opts.gt.display()
        )));
    }
    let fresh = |i: &ItemStates, s: LabelSource| i.state_of(s.artifact().stage()).is_none();
    let stage = match opts.stage {
        Some(s) => s,
        // The map this configuration exports, else the last one present.
        None => std::iter::once(label_source(config))
            .chain(LabelSource::ALL.into_iter().rev())
            .find(|&s| items.iter().any(|i| fresh(i, s)))
            .unwrap_or(LabelSource::Raw),
    };
    let mut not_fresh = 0;
    let n = space.classes.len();
    // conf[g][p]: g dataset class, p dataset class or n (= unlabelled / unmapped).
    let mut conf = vec![vec![0u64; n + 1]; n];
    let mut images = 0;
    let mut verifier = VerifierStats::default();
    let mut verifier_seen = false;
    let is_selected: Vec<bool> = (0..n).map(|c| selected.contains(&c)).collect();
    let (w, h) = (config.erp.width, config.erp.width / 2);
    let mut scored: Vec<&ItemStates> = Vec::new();
    for item in &items {
        let key = item.record.key();
        let Some(gt_rec) = gt_by_key.get(&key) else { continue };
        if !fresh(item, stage) {
            not_fresh += 1;
            continue;
        }
        let pred = stage.artifact().read(item, w, h)?;
        let gt = decode_gt(gt_rec, &space, w, h)
            .map_err(|detail| EvalError::Gt { item: key.as_path(), detail })?;
        images += 1;
        scored.push(item);
        for (&g, &p) in gt.iter().zip(pred.as_raw()) {
            if g == 255 || !is_selected[g as usize] {
                continue;
            }
            let pc = if p == 255 {
                n
            } else {
                space.from_vocab.get(p as usize).copied().flatten().map_or(n, |c| c as usize)
            };
            conf[g as usize][pc] += 1;
        }
        // Verifier statistics: the verdicts and the masks they are about, when the verifier
        // is fresh for this item.
        if item.state_of(crate::stages::verify::VERDICTS.stage()).is_none() {
            verifier_seen = true;
            verifier.add_item(item, &gt, w, &space)?;
        }
    }
    if images == 0 {
        return Err(EvalError::Usage(format!(
            "no item of {} has both ground truth under {} and a fresh `{stage}` label map{}",
            opts.out.display(),
            opts.gt.display(),
            if not_fresh > 0 {
                format!(" ({not_fresh} have a stale or unfinished one: run `curate run` first)")
            } else {
                String::new()
            }
        )));
    }
    let multi_view = scene::multi_view(&scored, &gt_by_key, stage, &space, &selected, (w, h))?;
    let (per_class, ious, accs) = class_scores(&conf, &selected, &space);
    let mean = |v: &[f64]| if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 };
    let frac = |a: u64, b: u64| (b > 0).then(|| a as f64 / b as f64);
    verifier.wrong_removed_fraction = frac(verifier.wrong_removed, verifier.mislabeled);
    verifier.correct_removed_fraction = frac(verifier.correct_removed, verifier.correct);
    Ok(EvalReport {
        dataset: space.name.clone(),
        classes: opts.classes.clone(),
        stage: stage.name().to_string(),
        images,
        miou: mean(&ious),
        macc: mean(&accs),
        per_class,
        verifier: verifier_seen.then_some(verifier),
        multi_view,
        not_fresh,
    })
}

/// The dataset classes `--classes` names: all, or a subset of the class space.
fn selected_classes(space: &ClassSpace, classes: &str) -> Result<Vec<usize>, EvalError> {
    if classes == "all" {
        return Ok((0..space.classes.len()).collect());
    }
    let names = space.subsets.get(classes).ok_or_else(|| {
        EvalError::Usage(format!(
            "--classes {}: {} has no such subset (known: all{})",
            classes,
            space.name,
            space.subsets.keys().map(|k| format!(", {k}")).collect::<String>()
        ))
    })?;
    Ok(names.iter().filter_map(|n| space.classes.iter().position(|c| c == n)).collect())
}

/// Per-class IoU and accuracy from the confusion counts `conf[g][p]`, with the IoUs and
/// accuracies of the classes that have ground-truth pixels (for the means).
fn class_scores(
    conf: &[Vec<u64>],
    selected: &[usize],
    space: &ClassSpace,
) -> (BTreeMap<String, ClassScore>, Vec<f64>, Vec<f64>) {
    let n = space.classes.len();
    let mut per_class = BTreeMap::new();
    let (mut ious, mut accs) = (Vec::new(), Vec::new());
    for &c in selected {
        let gt_pixels: u64 = conf[c].iter().sum();
        let tp = conf[c][c];
        let fp: u64 = (0..n).filter(|&g| g != c).map(|g| conf[g][c]).sum();
        let (iou, acc) = if gt_pixels == 0 {
            (None, None)
        } else {
            let iou = tp as f64 / (gt_pixels + fp) as f64;
            let acc = tp as f64 / gt_pixels as f64;
            ious.push(iou);
            accs.push(acc);
            (Some(iou), Some(acc))
        };
        per_class.insert(space.classes[c].clone(), ClassScore { iou, acc, gt_pixels });
    }
    (per_class, ious, accs)
}

/// The human-readable table.
pub fn table(r: &EvalReport) -> String {
    let mut s = format!(
        "{} ({} classes), stage {}, {} image(s)\n  mIoU {:6.2}   mAcc {:6.2}\n\n  {:<16} {:>7} {:>7} {:>12}\n",
        r.dataset,
        r.classes,
        r.stage,
        r.images,
        100.0 * r.miou,
        100.0 * r.macc,
        "class",
        "IoU",
        "Acc",
        "GT pixels"
    );
    let mut hidden = 0;
    for (name, c) in &r.per_class {
        if c.gt_pixels == 0 {
            hidden += 1;
            continue;
        }
        let f = |v: Option<f64>| v.map_or("     -".to_string(), |x| format!("{:6.2}", 100.0 * x));
        s.push_str(&format!(
            "  {:<16} {:>7} {:>7} {:>12}\n",
            name,
            f(c.iou),
            f(c.acc),
            c.gt_pixels
        ));
    }
    if hidden > 0 {
        s.push_str(&format!("  ({hidden} classes without ground-truth pixels not shown; they do not enter the means)\n"));
    }
    if r.not_fresh > 0 {
        s.push_str(&format!(
            "  ({} item(s) with ground truth left out: their {} map is not fresh; run `curate run`)\n",
            r.not_fresh, r.stage
        ));
    }
    if let Some(m) = &r.multi_view {
        s.push_str(&format!(
            "\n  3D ({} scene(s), {} panorama(s) with depth and pose, {} m voxels): mIoU {:6.2}   mAcc {:6.2}\n  cross-view consistency {} of {} voxels seen by two or more panoramas\n",
            m.scenes,
            m.panoramas,
            m.voxel_m,
            100.0 * m.miou_3d,
            100.0 * m.macc_3d,
            m.consistency.map_or("-".into(), |c| format!("{:.2}%", 100.0 * c)),
            m.voxels_multi_view
        ));
    }
    if let Some(v) = &r.verifier {
        let pct = |x: Option<f64>| x.map_or("-".into(), |x| format!("{:.1}%", 100.0 * x));
        s.push_str(&format!(
            "\n  verifier: wrong removed {}/{} ({}), correct removed {}/{} ({})\n",
            v.wrong_removed,
            v.mislabeled,
            pct(v.wrong_removed_fraction),
            v.correct_removed,
            v.correct,
            pct(v.correct_removed_fraction)
        ));
        if v.relabelled_right + v.relabelled_wrong + v.reconfirmed > 0 {
            s.push_str(&format!(
                "  relabelled: right {}, wrong {}; masks recovered {}; kept by the class question {} ({} right)\n",
                v.relabelled_right, v.relabelled_wrong, v.recovered, v.reconfirmed, v.reconfirmed_right
            ));
        }
    }
    s
}
