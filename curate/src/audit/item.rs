//! One item's part of the report: its masks' rows, its pixel counts and confusion against
//! the ground truth, and (with a sink) its crops and panorama page.

use std::collections::BTreeMap;

use super::AuditError;
use super::collect::{ConsensusCell, Gt, List, MaskRow, PanoMask, Panorama, Sink, slug};
use crate::artifacts::ItemView;
use crate::datasets::Record;
use crate::eval::gt::decode_gt;
use crate::freshness::{ItemStates, State};
use crate::masks::BitMask;
use crate::stages::StageId;
use crate::stages::matching::Matches;
use crate::stages::verify::VerdictRecord;
use crate::vocab::Vocabulary;

fn erp_of(rec: &Record, width: u32) -> Result<projection::Rgb8, AuditError> {
    let erp = projection::Erp::new(width).map_err(|e| AuditError::Empty(e.to_string()))?;
    Ok(crate::imageio::load_erp(&rec.rgb, erp, 0)?.rgb)
}

/// What one item adds to the report.
pub(super) struct ItemPart {
    pub(super) masks: u64,
    pub(super) verified: bool,
    pub(super) rows: Vec<MaskRow>,
    pub(super) pixels: Vec<u64>,
    pub(super) confusion: Vec<Vec<u64>>,
    pub(super) consensus: BTreeMap<String, u64>,
}

/// Reads a failed verify stage's verdicts: they are kept for exactly this report although
/// the stage is not fresh.
struct Unchecked<'a>(&'a ItemStates);

impl ItemView for Unchecked<'_> {
    fn item_dir(&self) -> &std::path::Path {
        &self.0.dir
    }

    fn item_name(&self) -> String {
        self.0.item_name()
    }

    fn state_of(&self, _: StageId) -> Option<String> {
        None
    }
}

/// One item's part, `None` when its masks or matches are not fresh; with a sink, its
/// crops and panorama page are written on the way.
pub(super) fn item_part(
    item: &ItemStates,
    vocab: &Vocabulary,
    gt: Option<&Gt>,
    source: crate::stages::export::LabelSource,
    (w, h): (u32, u32),
    sink: Option<&dyn Sink>,
) -> Result<Option<ItemPart>, AuditError> {
    let fresh = |s: StageId| item.state_of(s).is_none();
    if !fresh(StageId::Sam3) || !fresh(StageId::Match) {
        return Ok(None);
    }
    let key = item.record.key().as_path();
    let masks_fp = item.fresh().remove(&StageId::Sam3).unwrap_or_default();
    let records = crate::stages::sam3::MASKS.read(item)?;
    let masks = crate::stages::sam3::decode_masks(&records)
        .map_err(|e| AuditError::Empty(format!("{key}: {e}")))?;
    let matches = crate::stages::matching::MATCHES.read(item)?;
    let verify = item.decision(StageId::Verify).map(|d| d.state());
    let verified = matches!(verify, Some(State::Done | State::Failed))
        && crate::stages::verify::VERDICTS.path(&item.dir).is_file();
    let verdicts: BTreeMap<u32, VerdictRecord> = if verified {
        crate::stages::verify::VERDICTS
            .read(&Unchecked(item))?
            .into_iter()
            .map(|v| (v.mask, v))
            .collect()
    } else {
        BTreeMap::new()
    };
    // The final map (the one export writes) for the pixel counts and the confusion.
    let final_map = match source.artifact() {
        a if fresh(a.stage()) => Some(a.read(item, w, h)?),
        _ => None,
    };
    let pixels = pixel_counts(final_map.as_ref(), vocab.len());
    let gt_map = match (gt, gt.and_then(|g| g.by_key.get(&key))) {
        (Some(g), Some(rec)) => Some(
            decode_gt(rec, &g.space, w, h)
                .map_err(|e| AuditError::Empty(format!("{key}: ground truth: {e}")))?,
        ),
        _ => None,
    };
    let confusion = match (gt, &gt_map, &final_map) {
        (Some(g), Some(gm), Some(fm)) => confusion(g, gm, fm.as_raw()),
        _ => Vec::new(),
    };
    let (cells, decisions) = consensus_cells(item, vocab)?;
    let at = MaskCtx {
        key: &key,
        cells: &cells,
        masks_fp: &masks_fp,
        gt,
        gt_map: gt_map.as_ref(),
        w,
        outlines: sink.is_some(),
    };
    let (rows, pano_masks) = mask_rows(&at, &matches, &masks, &verdicts);
    let mut maps = Vec::new();
    for (name, a) in [
        ("raw", &crate::stages::matching::SEMANTIC_RAW),
        ("matched", &crate::stages::matching::SEMANTIC_MATCHED),
        ("verified", &crate::stages::verify::SEMANTIC_VERIFIED),
        ("consensus", &crate::stages::consensus::SEMANTIC_CONSENSUS),
    ] {
        if fresh(a.stage()) && a.path(&item.dir).is_file() {
            maps.push((name.to_string(), a.path(&item.dir)));
        }
    }
    if let Some(sink) = sink {
        // Every mask's crop (the panorama page shows them all; the kept sample is drawn
        // only at the end), and the panorama's page.
        let erp = erp_of(&item.record, w)?;
        let index: BTreeMap<u32, usize> =
            records.iter().enumerate().map(|(k, m)| (m.id, k)).collect();
        for row in &rows {
            if let Some(&k) = index.get(&row.mask) {
                sink.crop(row, &erp, &masks[k])?;
            }
        }
        let pano = Panorama {
            item: key,
            source: item.record.rgb.clone(),
            work_dir: item.dir.clone(),
            maps,
            size: [w, h],
            masks: pano_masks,
        };
        sink.panorama(&pano, &rows)?;
    }
    Ok(Some(ItemPart {
        masks: records.len() as u64,
        verified,
        rows,
        pixels,
        confusion,
        consensus: decisions,
    }))
}

/// The masks of a fresh `consensus` per mask id, and its decisions counted (with the shared
/// verdicts it applied); nothing where it is not fresh or absent.
type Cells = (BTreeMap<u32, ConsensusCell>, BTreeMap<String, u64>);

fn consensus_cells(item: &ItemStates, vocab: &Vocabulary) -> Result<Cells, AuditError> {
    use crate::stages::consensus::{CONSENSUS, SharedOutcome};
    if item.state_of(StageId::Consensus).is_some() || !CONSENSUS.path(&item.dir).is_file() {
        return Ok(Default::default());
    }
    let file = CONSENSUS.read(item)?;
    let name = |id: Option<u32>| id.map(|c| vocab.name(c as usize).to_string());
    let name_of = |v: &serde_json::Value| v.as_str().unwrap_or_default().to_string();
    let mut cells = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for m in file.masks {
        let mut votes: Vec<(String, u64)> =
            m.votes.iter().map(|(c, n)| (vocab.name(*c as usize).to_string(), *n)).collect();
        votes.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        let decision = serde_json::to_value(m.decision).map(|v| name_of(&v)).unwrap_or_default();
        *counts.entry(decision.clone()).or_default() += 1;
        let cell = ConsensusCell {
            decision,
            after: name(m.after),
            votes,
            shared: None,
            shared_removed: false,
        };
        cells.insert(m.mask, cell);
    }
    for s in file.shared {
        let outcome = serde_json::to_value(s.outcome).map(|v| name_of(&v)).unwrap_or_default();
        let said = format!("{outcome}: the verdict of {} mask {}", s.from_image, s.from_mask);
        *counts.entry("shared verdicts applied".into()).or_default() += 1;
        let cell = cells.entry(s.mask).or_insert_with(|| ConsensusCell {
            decision: "undecided".into(),
            after: name(s.label),
            votes: Vec::new(),
            shared: None,
            shared_removed: false,
        });
        cell.shared = Some(said);
        cell.shared_removed = s.outcome == SharedOutcome::Removed;
    }
    Ok((cells, counts))
}

/// Where one item's masks are listed from: its name, its masks' fingerprint, its ground
/// truth (when given and found) and whether the panorama page draws outlines.
struct MaskCtx<'a> {
    key: &'a str,
    cells: &'a BTreeMap<u32, ConsensusCell>,
    masks_fp: &'a str,
    gt: Option<&'a Gt>,
    gt_map: Option<&'a Vec<u8>>,
    w: u32,
    outlines: bool,
}

/// The report's rows of one item's matched masks (the listed ones) and its panorama
/// page's masks (all of them).
fn mask_rows(
    at: &MaskCtx<'_>,
    matches: &Matches,
    masks: &[BitMask],
    verdicts: &BTreeMap<u32, VerdictRecord>,
) -> (Vec<MaskRow>, Vec<PanoMask>) {
    let n_gt = at.gt.map_or(0, |g| g.space.classes.len());
    let mut rows = Vec::new();
    let mut pano_masks = Vec::new();
    for (k, info) in matches.masks.iter().enumerate() {
        let Some(bits) = masks.get(k) else { continue };
        let v = verdicts.get(&info.mask);
        let cell = at.cells.get(&info.mask);
        // A mask that took another view's verdict (`share_across_views`) is listed with it.
        let shared = cell.filter(|c| c.shared.is_some());
        let verdict = v
            .map(|v| v.verdict)
            .map(|x| {
                serde_json::to_value(x)
                    .ok()
                    .and_then(|s| s.as_str().map(str::to_string))
                    .unwrap_or_default()
            })
            .or_else(|| shared.map(|_| "shared".to_string()));
        let removed = v.is_some_and(|v| v.removed) || shared.is_some_and(|c| c.shared_removed);
        let list = match (&info.label, verdict.as_deref()) {
            (None, _) => List::Unlabelled,
            (Some(_), Some("unparsed" | "failed")) => List::Problems,
            (Some(_), _) if removed => List::Removed,
            (Some(_), Some(_)) => List::Kept,
            // Labelled but not verified (the verifier is off, or not done): not listed.
            (Some(_), None) => {
                pano_masks.push(PanoMask {
                    mask: info.mask,
                    label: info.class.clone(),
                    label_id: info.label,
                    removed,
                    verdict: None,
                    path: if at.outlines {
                        super::assets::outline_path(bits, 2)
                    } else {
                        String::new()
                    },
                });
                continue;
            }
        };
        // With ground truth: the majority class inside the mask.
        let gt_class = at.gt_map.and_then(|gm| majority(gm, bits, at.w, n_gt));
        let verifier_wrong = match (at.gt, gt_class, info.label, verdict.as_deref()) {
            (Some(g), Some(gc), Some(l), Some("correct" | "incorrect")) => {
                let right = g.space.from_vocab.get(l as usize).copied().flatten() == Some(gc as u8);
                Some(right == removed)
            }
            _ => None,
        };
        rows.push(MaskRow {
            item: at.key.to_string(),
            masks: at.masks_fp.to_string(),
            mask: info.mask,
            label: info.class.clone(),
            label_id: info.label,
            verdict: verdict.clone(),
            removed,
            reply: v.map(|v| v.reply.clone()).unwrap_or_default(),
            error: v.and_then(|v| v.error.clone()),
            area: info.area,
            best_iou: info.best_iou,
            second: info.second.as_ref().map(|s| (s.class.clone(), s.iou)),
            gt: gt_class.zip(at.gt).map(|(c, g)| g.space.classes[c].clone()),
            verifier_wrong,
            consensus: cell.cloned(),
            list,
            crop: format!("assets/crops/{}-{}.jpg", slug(at.key), info.mask),
        });
        pano_masks.push(PanoMask {
            mask: info.mask,
            label: info.class.clone(),
            label_id: info.label,
            removed,
            verdict,
            path: if at.outlines { super::assets::outline_path(bits, 2) } else { String::new() },
        });
    }
    (rows, pano_masks)
}

/// The pixels of each class in the final map.
fn pixel_counts(map: Option<&projection::Gray8>, classes: usize) -> Vec<u64> {
    let mut pixels = vec![0u64; classes];
    if let Some(m) = map {
        for &v in m.as_raw() {
            if let Some(p) = pixels.get_mut(v as usize) {
                *p += 1;
            }
        }
    }
    pixels
}

/// `confusion[g][p]`: ground-truth class g against the final map's class p in the ground
/// truth's class space (p = n: unlabelled or unmapped).
fn confusion(g: &Gt, gm: &[u8], fm: &[u8]) -> Vec<Vec<u64>> {
    let n = g.space.classes.len();
    let mut confusion = vec![vec![0u64; n + 1]; n];
    for (&gv, &pv) in gm.iter().zip(fm) {
        if gv == 255 {
            continue;
        }
        let pc = if pv == 255 {
            n
        } else {
            g.space.from_vocab.get(pv as usize).copied().flatten().map_or(n, |c| c as usize)
        };
        confusion[gv as usize][pc] += 1;
    }
    confusion
}

/// The ground truth's majority class inside `bits` (ties to the lower id), if any pixel
/// of it has ground truth.
fn majority(gm: &[u8], bits: &BitMask, w: u32, classes: usize) -> Option<usize> {
    let mut hist = vec![0u64; classes];
    for (x, y) in bits.pixels() {
        let gv = gm[(y * w + x) as usize];
        if gv != 255 {
            hist[gv as usize] += 1;
        }
    }
    hist.iter()
        .enumerate()
        .max_by_key(|(i, c)| (**c, std::cmp::Reverse(*i)))
        .filter(|(_, c)| **c > 0)
        .map(|(i, _)| i)
}
