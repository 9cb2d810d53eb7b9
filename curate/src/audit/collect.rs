//! Gathering the audit's data from a work directory: every labelled mask's verdict, the
//! lists a curator pages through (removed, unparsed or failed, a seeded sample of the kept
//! ones, the unlabelled ones), per-class counts and, with ground truth, the confusion of
//! the final labels and the masks the verifier got wrong.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use super::AuditError;
use super::item::{ItemPart, item_part};
use crate::config::Config;
use crate::datasets::Record;
use crate::eval::gt::ClassSpace;
use crate::freshness::ItemStates;
use crate::pipeline::plan;
use crate::stages::export::label_source;
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;

/// Ground truth to compare with (`--gt DIR --dataset D`).
#[derive(Debug, Clone)]
pub struct GtOptions {
    /// The ground-truth folder.
    pub dir: PathBuf,
    /// Its class space (as `curate eval --dataset`).
    pub dataset: String,
    /// A plain folder's class table (as `curate eval --gt-classes`).
    pub classes: Option<PathBuf>,
}

/// Which list a mask is shown in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum List {
    /// Removed by the verifier.
    Removed,
    /// The verifier could not judge it (unparsed reply, failed request).
    Problems,
    /// Kept by the verifier (a seeded sample).
    Kept,
    /// No class matched it.
    Unlabelled,
}

impl List {
    /// Every list, in page order.
    pub const ALL: [List; 4] = [List::Removed, List::Problems, List::Kept, List::Unlabelled];

    /// Its folder name.
    pub fn name(self) -> &'static str {
        match self {
            List::Removed => "removed",
            List::Problems => "problems",
            List::Kept => "kept",
            List::Unlabelled => "unlabelled",
        }
    }

    /// Its heading.
    pub fn title(self) -> &'static str {
        match self {
            List::Removed => "removed by the verifier",
            List::Problems => "unparsed or failed",
            List::Kept => "kept (a random sample)",
            List::Unlabelled => "unlabelled by matching",
        }
    }
}

/// One mask as the audit shows it.
#[derive(Debug, Clone, Serialize)]
pub struct MaskRow {
    /// `dataset/scene/image`.
    pub item: String,
    /// Mask id in `masks.json`.
    pub mask: u32,
    /// The fingerprint of the `sam3` result the id belongs to (a decision on this mask
    /// applies only to these masks).
    pub masks: String,
    /// The label matching gave it (none when unlabelled).
    pub label: Option<String>,
    /// Its class id.
    pub label_id: Option<u32>,
    /// correct, incorrect, unparsed, failed (none when not verified).
    pub verdict: Option<String>,
    /// Dropped from the verified map.
    pub removed: bool,
    /// The model's reply (as stored: long ones keep head and tail).
    pub reply: String,
    /// Why the request failed.
    pub error: Option<String>,
    /// Mask pixels.
    pub area: u64,
    /// Best IoU over the regions (the label's when labelled).
    pub best_iou: f64,
    /// The best class other than the best one, and its IoU.
    pub second: Option<(String, f64)>,
    /// The ground-truth class most of the mask's pixels have (with `--gt`).
    pub gt: Option<String>,
    /// With `--gt`: the verifier removed a correct label or kept a wrong one.
    pub verifier_wrong: Option<bool>,
    /// What `consensus` did with it, where that stage is fresh.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub consensus: Option<ConsensusCell>,
    /// The list it is shown in.
    pub list: List,
    /// The crop, relative to the report folder.
    pub crop: String,
}

/// What `consensus` did with one mask (docs/consensus.md), beside the verifier's verdict.
#[derive(Debug, Clone, Serialize)]
pub struct ConsensusCell {
    /// confirmed, relabelled, filled, flagged, unseen, curated.
    pub decision: String,
    /// Its class after consensus (none: unlabelled).
    pub after: Option<String>,
    /// The other panoramas' votes, most first: (class, votes).
    pub votes: Vec<(String, u64)>,
    /// With shared verdicts: the panorama and mask whose verdict it took, and what it made.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shared: Option<String>,
    /// That shared verdict removed it (it is listed with the verifier's removals).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub shared_removed: bool,
}

/// Per-class counts (vocabulary classes).
#[derive(Debug, Clone, Default, Serialize)]
pub struct ClassRow {
    /// Labelled masks the verifier judged.
    pub verified: u64,
    /// Kept.
    pub kept: u64,
    /// Removed.
    pub removed: u64,
    /// Unparsed or failed.
    pub problems: u64,
    /// Unlabelled masks whose second-best class this is.
    pub unlabelled_near: u64,
    /// Pixels of this class in the final label maps.
    pub pixels: u64,
    /// Share of all labelled pixels.
    pub pixel_share: f64,
}

/// Confusion of the final labels against ground truth, in the dataset's class space.
#[derive(Debug, Clone, Serialize)]
pub struct Confusion {
    /// Class space.
    pub dataset: String,
    /// Its classes (rows; columns are these and "none").
    pub classes: Vec<String>,
    /// Pixel counts `[gt][predicted]`, predicted index `classes.len()` = unlabelled.
    pub counts: Vec<Vec<u64>>,
    /// Labelled masks the verifier judged wrongly (removed correct, kept wrong).
    pub verifier_wrong: u64,
    /// Labelled masks judged, with a ground-truth majority.
    pub judged: u64,
}

/// One panorama of the report.
#[derive(Debug, Clone, Serialize)]
pub struct Panorama {
    /// `dataset/scene/image`.
    pub item: String,
    /// The source image.
    pub source: PathBuf,
    /// The item's work folder.
    pub work_dir: PathBuf,
    /// Fresh label maps in pipeline order: (`raw` | `matched` | `verified`, file).
    pub maps: Vec<(String, PathBuf)>,
    /// Working size.
    pub size: [u32; 2],
    /// Every mask with its outline (SVG path in ERP pixels) and how it ended.
    pub masks: Vec<PanoMask>,
}

/// A mask on a panorama page.
#[derive(Debug, Clone, Serialize)]
pub struct PanoMask {
    /// Mask id.
    pub mask: u32,
    /// Its label, if any.
    pub label: Option<String>,
    /// Its class id, if any.
    pub label_id: Option<u32>,
    /// Removed by the verifier.
    pub removed: bool,
    /// Its verdict, if judged.
    pub verdict: Option<String>,
    /// Outline.
    pub path: String,
}

/// The report's data (also `--json`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Report {
    /// Items in the work directory.
    pub items: usize,
    /// Items with a fresh (or failed) verify stage.
    pub verified_items: usize,
    /// Items whose SAM3 or match stage is not fresh: left out.
    pub not_fresh: usize,
    /// SAM3 masks.
    pub sam3_masks: u64,
    /// Masks labelled by matching.
    pub labelled_masks: u64,
    /// Kept by the verifier.
    pub kept: u64,
    /// Removed.
    pub removed: u64,
    /// Unparsed.
    pub unparsed: u64,
    /// Failed.
    pub failed: u64,
    /// Unlabelled masks.
    pub unlabelled: u64,
    /// Which map the labels come from.
    pub label_source: String,
    /// Per vocabulary class.
    pub per_class: BTreeMap<String, ClassRow>,
    /// The listed masks, list by list, each in a stable order.
    pub lists: BTreeMap<List, Vec<MaskRow>>,
    /// With `--gt`.
    pub confusion: Option<Confusion>,
    /// Panorama pages written.
    pub panorama_pages: usize,
    /// With a fresh `consensus`: its decisions over all masks, by decision.
    pub consensus: BTreeMap<String, u64>,
}

/// A stable pseudo-random rank of a mask for the seeded sample.
fn rank(seed: u64, item: &str, mask: u32) -> u64 {
    let h = blake3::hash(format!("{seed}\0{item}\0{mask}").as_bytes());
    let mut b = [0u8; 8];
    b.copy_from_slice(&h.as_bytes()[..8]);
    u64::from_le_bytes(b)
}

/// A file name for an item (`synth/scene/pano` → `synth__scene__pano`).
pub fn slug(item: &str) -> String {
    item.replace('/', "__")
}

pub(super) struct Gt {
    pub(super) space: ClassSpace,
    pub(super) by_key: BTreeMap<String, Record>,
}

fn load_gt(opts: &GtOptions, vocab: &Vocabulary) -> Result<Gt, AuditError> {
    let space = ClassSpace::load(&opts.dataset, vocab, opts.classes.as_deref())
        .map_err(|e| AuditError::Empty(format!("--dataset {}: {e}", opts.dataset)))?;
    let disc = crate::datasets::discover(&opts.dir, None)
        .map_err(|e| AuditError::Empty(format!("--gt: {e}")))?;
    let by_key = disc
        .records
        .into_iter()
        .filter(|r| r.gt_label.is_some())
        .map(|r| (r.key().as_path(), r))
        .collect();
    Ok(Gt { space, by_key })
}

/// Where the report's files go while it is collected; `None` collects the data only
/// (`--json`).
pub trait Sink: Sync {
    /// Writes the crop of a listed mask (the panorama at the working size is given).
    fn crop(
        &self,
        row: &MaskRow,
        erp: &projection::Rgb8,
        mask: &crate::masks::BitMask,
    ) -> Result<(), AuditError>;
    /// Writes a panorama's page.
    fn panorama(&self, pano: &Panorama, rows: &[MaskRow]) -> Result<(), AuditError>;
}

/// Items processed at once: memory stays bounded by this, not by the dataset.
const CHUNK: usize = 256;

/// Collects the report of the work directory `out` judged with its effective `config`;
/// with a sink, the crops and panorama pages are written on the way.
pub fn collect(
    out: &std::path::Path,
    config: &Config,
    gt: Option<&GtOptions>,
    sink: Option<&dyn Sink>,
) -> Result<Report, AuditError> {
    use rayon::prelude::*;
    let work = WorkDir::new(out);
    let stages = plan(config, &work)?;
    let vocab = Vocabulary::load(&config.vocabulary.classes).map_err(AuditError::Empty)?;
    let records = work.known_items();
    if records.is_empty() {
        return Err(AuditError::Empty(format!("{} has no processed items", out.display())));
    }
    let gt = gt.map(|g| load_gt(g, &vocab)).transpose()?;
    let source = label_source(config);
    let (w, h) = (config.erp.width, config.erp.width / 2);
    let mut r =
        Report { items: records.len(), label_source: source.name().into(), ..Default::default() };
    let n_gt = gt.as_ref().map_or(0, |g| g.space.classes.len());
    let mut conf = vec![vec![0u64; n_gt + 1]; n_gt];
    let (mut judged, mut wrong) = (0u64, 0u64);
    // The kept masks: the `kept_sample` smallest ranks, so the same seed shows the same ones.
    let want = config.audit.kept_sample as usize;
    let mut kept: std::collections::BinaryHeap<(u64, String, u32, KeptRow)> = Default::default();
    for chunk in records.chunks(CHUNK) {
        let parts: Vec<Result<Option<ItemPart>, AuditError>> = chunk
            .par_iter()
            .map(|rec| {
                let item = ItemStates::evaluate(&stages, &work, rec.clone());
                item_part(&item, &vocab, gt.as_ref(), source, (w, h), sink)
            })
            .collect();
        for part in parts {
            let Some(p) = part? else {
                r.not_fresh += 1;
                continue;
            };
            r.sam3_masks += p.masks;
            for (d, n) in &p.consensus {
                *r.consensus.entry(d.clone()).or_default() += n;
            }
            r.verified_items += usize::from(p.verified);
            r.panorama_pages += usize::from(sink.is_some());
            for (c, n) in p.pixels.iter().enumerate() {
                if *n > 0 {
                    r.per_class.entry(vocab.name(c).to_string()).or_default().pixels += n;
                }
            }
            for (g, row) in p.confusion.iter().enumerate() {
                for (q, n) in row.iter().enumerate() {
                    conf[g][q] += n;
                }
            }
            for row in p.rows {
                count(&mut r, &row, &mut judged, &mut wrong);
                if row.list == List::Kept {
                    let key =
                        (rank(config.audit.seed, &row.item, row.mask), row.item.clone(), row.mask);
                    if want > 0
                        && (kept.len() < want
                            || kept
                                .peek()
                                .is_some_and(|t| (t.0, &t.1, t.2) > (key.0, &key.1, key.2)))
                    {
                        kept.push((key.0, key.1, key.2, KeptRow(row)));
                        if kept.len() > want {
                            kept.pop();
                        }
                    }
                } else {
                    r.lists.entry(row.list).or_default().push(row);
                }
            }
        }
    }
    let labelled_px: u64 = r.per_class.values().map(|c| c.pixels).sum();
    for c in r.per_class.values_mut() {
        c.pixel_share = if labelled_px > 0 { c.pixels as f64 / labelled_px as f64 } else { 0.0 };
    }
    let mut sample: Vec<MaskRow> = kept.into_iter().map(|t| t.3.0).collect();
    sample.sort_by(|a, b| (&a.item, a.mask).cmp(&(&b.item, b.mask)));
    r.lists.insert(List::Kept, sample);
    for l in List::ALL {
        r.lists.entry(l).or_default();
    }
    if let Some(g) = gt {
        r.confusion = Some(Confusion {
            dataset: g.space.name.clone(),
            classes: g.space.classes.clone(),
            counts: conf,
            verifier_wrong: wrong,
            judged,
        });
    }
    Ok(r)
}

/// A kept row in the sample heap (ordered by its rank key only).
struct KeptRow(MaskRow);

impl PartialEq for KeptRow {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}
impl Eq for KeptRow {}
impl PartialOrd for KeptRow {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for KeptRow {
    fn cmp(&self, _: &Self) -> std::cmp::Ordering {
        std::cmp::Ordering::Equal
    }
}

fn count(r: &mut Report, row: &MaskRow, judged: &mut u64, wrong: &mut u64) {
    match &row.label {
        Some(l) => {
            r.labelled_masks += 1;
            let c = r.per_class.entry(l.clone()).or_default();
            match row.verdict.as_deref() {
                Some("unparsed") => {
                    r.unparsed += 1;
                    c.problems += 1;
                }
                Some("failed") => {
                    r.failed += 1;
                    c.problems += 1;
                }
                _ => {}
            }
            if row.verdict.is_some() {
                c.verified += 1;
                if row.removed {
                    r.removed += 1;
                    c.removed += 1;
                } else if row.verdict.as_deref() != Some("failed") {
                    r.kept += 1;
                    c.kept += 1;
                }
            }
            if let Some(wr) = row.verifier_wrong {
                *judged += 1;
                *wrong += u64::from(wr);
            }
        }
        None => {
            r.unlabelled += 1;
            if let Some((s, _)) = &row.second {
                r.per_class.entry(s.clone()).or_default().unlabelled_near += 1;
            }
        }
    }
}
