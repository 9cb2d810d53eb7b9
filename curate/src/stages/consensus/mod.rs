//! Stage `consensus` (docs/consensus.md): the panoramas of a scene check each other. Each
//! mask's pixels are lifted through the panorama's depth and pose and looked up in every
//! other panorama of the scene that sees them (occlusion tested against that panorama's
//! depth); the labels found there vote, and the mask is confirmed, relabelled to the class
//! the other views agree on, or flagged, and unlabelled masks take a class where the views
//! agree. A scene stage: the other panoramas' label maps, depths and poses are its inputs.

pub mod points;
mod records;
mod shared;
mod votes;

use serde::Serialize;

pub use self::records::{
    CONSENSUS, ConsensusFile, ConsensusRecord, INSTANCES_CONSENSUS, MaskConsensus, NeighbourInfo,
    RECORD, SEMANTIC_CONSENSUS,
};
pub use self::shared::SharedOutcome;
pub use self::votes::{Decision, Tally, Thresholds, decide};
use super::matching::{INSTANCES_MATCHED, SEMANTIC_MATCHED};
use super::sam3::{MASKS, decode_masks};
use super::verify::{INSTANCES_VERIFIED, SEMANTIC_VERIFIED};
use super::{ItemCtx, LoadError, Recorded, Sibling, StageError, StageId, StageRun, StageSpec};
use crate::artifacts::{Artifact, Gray16Png, GrayPng, IdMap};
use crate::config::{Config, ConsensusConfig, OnDisagreement};
use crate::datasets::{DepthMap, load_depth};
use crate::masks::BitMask;
use crate::store::StageWriter;
use crate::workdir::read_item;
use projection::Occlusion;

/// What decides `consensus`: its keys, and which map the votes come from.
#[derive(Debug, Clone, Serialize)]
struct ConsensusParams {
    consensus: ConsensusConfig,
    /// `verified` or `matched`: the map every panorama starts from and votes with.
    from: &'static str,
    width: u32,
    /// `verify.share_across_views`: the shared verdicts are applied first (left out when off).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    shared_verdicts: bool,
}

/// Which stage's maps consensus starts from and reads in the other panoramas.
fn from_stage(config: &Config) -> StageId {
    if config.verify.enabled { StageId::Verify } else { StageId::Match }
}

/// The `consensus` stage's spec.
pub fn spec(config: &Config) -> Result<StageSpec, LoadError> {
    let from = from_stage(config);
    let params = ConsensusParams {
        // The point clouds' voxel is not the stage's: they are written after the run.
        consensus: ConsensusConfig { voxel_m: 0.0, ..config.consensus.clone() },
        from: if from == StageId::Verify { "verified" } else { "matched" },
        width: config.erp.width,
        shared_verdicts: from == StageId::Verify && config.verify.share_across_views,
    };
    let mut upstream = vec![StageId::Sam3, StageId::Match];
    if from == StageId::Verify {
        upstream.push(StageId::Verify);
    }
    Ok(StageSpec::new(StageId::Consensus, params, |p, _| {
        let c = &p.consensus;
        let stage = ConsensusStage {
            from: if p.from == "verified" { StageId::Verify } else { StageId::Match },
            width: p.width,
            step: c.sample_step,
            occlusion: Occlusion { abs_m: c.occlusion_abs_m, rel: c.occlusion_rel },
            thresholds: Thresholds {
                min_seen: c.min_seen,
                confirm: c.confirm,
                relabel: c.relabel,
                relabel_views: c.relabel_views,
                relabel_labelled: c.on_disagreement == OnDisagreement::Relabel,
                fill: c.fill_unlabelled,
            },
            fill_pixels: c.fill_pixels,
            shared_verdicts: p.shared_verdicts,
        };
        Ok(Box::new(stage) as Box<dyn StageRun>)
    })?
    .with_overrides()
    .with_upstream(upstream)
    .with_scene(vec![from]))
}

/// The `consensus` stage.
pub struct ConsensusStage {
    from: StageId,
    width: u32,
    step: u32,
    occlusion: Occlusion,
    thresholds: Thresholds,
    fill_pixels: bool,
    shared_verdicts: bool,
}

/// The maps of the stage consensus starts from.
fn maps(from: StageId) -> (&'static Artifact<GrayPng>, &'static Artifact<Gray16Png>) {
    if from == StageId::Verify {
        (&SEMANTIC_VERIFIED, &INSTANCES_VERIFIED)
    } else {
        (&SEMANTIC_MATCHED, &INSTANCES_MATCHED)
    }
}

/// A panorama ready to be looked into: its label map and its depth.
struct View {
    labels: Vec<u8>,
    depth: DepthMap,
}

impl ConsensusStage {
    fn size(&self) -> (u32, u32) {
        (self.width, self.width / 2)
    }

    /// Loads another panorama: its map and depth, or why it cannot be used.
    fn sibling(&self, s: &Sibling) -> Result<View, String> {
        let record = read_item(&s.dir).ok_or("no item.json")?;
        let depth = load_depth(&record).map_err(|e| e.to_string())?;
        let (w, h) = self.size();
        let (sem_art, inst_art) = maps(self.from);
        let cannot = |e: &dyn std::fmt::Display| format!("its labels cannot be read: {e}");
        let mut sem = sem_art.read(s, w, h).map_err(|e| cannot(&e))?;
        if self.shared_verdicts {
            let inst = inst_art.read(s, w, h).map_err(|e| cannot(&e))?;
            sem = shared::apply(s, sem, inst).map_err(|e| cannot(&e))?.0;
        }
        Ok(View { labels: sem.into_raw(), depth })
    }

    /// Passes the item's labels on unchanged, saying why.
    fn unchanged(
        &self,
        out: &mut StageWriter,
        sem: projection::Gray8,
        inst: &[u16],
        file: ConsensusFile,
        mut record: ConsensusRecord,
    ) -> Result<Recorded, StageError> {
        let (w, h) = self.size();
        out.put(&SEMANTIC_CONSENSUS, &sem)?;
        out.put(&INSTANCES_CONSENSUS, &IdMap { width: w, height: h, ids: inst })?;
        record.neighbours_skipped = file.neighbours.iter().filter(|n| !n.used).count() as u64;
        out.put(&CONSENSUS, &file)?;
        Ok(RECORD.record(&record)?)
    }
}

/// Per other panorama used (its index in `neighbours`), for every sampled label pixel of this
/// one: the label it sees there (255: seen, unlabelled), or nothing where it does not see it.
type Looked = Vec<(u32, Vec<Option<u8>>)>;

/// What deciding an item's masks gives: the masks, their labels after, and the entries of
/// `consensus.json`.
struct Decided {
    masks: Vec<BitMask>,
    after: Vec<Option<u32>>,
    entries: Vec<MaskConsensus>,
}

impl StageRun for ConsensusStage {
    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Recorded, StageError> {
        let (w, h) = self.size();
        let (sem_art, inst_art) = maps(self.from);
        let (mut sem, mut inst) = (sem_art.read(item, w, h)?, inst_art.read(item, w, h)?);
        let mut record = ConsensusRecord::default();
        let mut shared = Vec::new();
        if self.shared_verdicts {
            (sem, inst, shared) = shared::apply(item, sem, inst)?;
            record.count_shared(&shared);
        }
        let own = match load_depth(item.record) {
            Ok(d) => d,
            Err(e) => {
                record.without_geometry = 1;
                let file = ConsensusFile::unchanged(e.to_string(), Vec::new(), shared);
                return self.unchanged(out, sem, &inst, file, record);
            }
        };
        let (mut neighbours, views) = self.neighbours(item);
        if views.is_empty() {
            let why = if neighbours.is_empty() {
                "the only panorama of its scene".to_string()
            } else {
                "no other panorama of its scene can be used".to_string()
            };
            let file = ConsensusFile::unchanged(why, neighbours, shared);
            return self.unchanged(out, sem, &inst, file, record);
        }
        let looked = self.look_up(&own, &views, &mut neighbours)?;
        record.neighbours = views.len() as u64;
        record.neighbours_skipped = neighbours.iter().filter(|n| !n.used).count() as u64;
        drop(views);
        let Decided { masks, after, entries } =
            self.decide_masks(item, sem.as_raw(), &inst, &looked, &mut record)?;
        let refs: Vec<&BitMask> = masks.iter().collect();
        let (mut class_map, inst_map) = super::matching::core::compose(&refs, &after, w, h);
        if self.fill_pixels {
            let step = self.step.max(1);
            record.filled_pixels =
                fill_pixels(&mut class_map, &looked, (w, h), (w.div_ceil(step), step));
        }
        let sem = projection::Gray8::from_raw(w, h, class_map)
            .map_err(|e| StageError::item_from("the consensus label map", e))?;
        out.put(&SEMANTIC_CONSENSUS, &sem)?;
        out.put(&INSTANCES_CONSENSUS, &IdMap { width: w, height: h, ids: &inst_map })?;
        let file = ConsensusFile { passed_unchanged: None, neighbours, shared, masks: entries };
        out.put(&CONSENSUS, &file)?;
        Ok(RECORD.record(&record)?)
    }
}

impl ConsensusStage {
    /// The other panoramas of the item's scene: each one's entry, and the views of those that
    /// can be used (with their entry's index).
    fn neighbours(&self, item: &ItemCtx<'_>) -> (Vec<NeighbourInfo>, Vec<(usize, View)>) {
        let mut neighbours = Vec::new();
        let mut views = Vec::new();
        for (name, dir) in crate::workdir::scene_siblings(&item.dir) {
            let s = Sibling { name: name.clone(), dir };
            let (used, skipped) = match self.sibling(&s) {
                Ok(v) => {
                    views.push((neighbours.len(), v));
                    (true, None)
                }
                Err(why) => (false, Some(why)),
            };
            neighbours.push(NeighbourInfo { image: name, used, skipped, overlap: None });
        }
        (neighbours, views)
    }

    /// Looks every sampled label pixel up in each view ([`Looked`]), and notes in `neighbours`
    /// the share of this panorama's sampled pixels with depth that each view sees.
    fn look_up(
        &self,
        own: &DepthMap,
        views: &[(usize, View)],
        neighbours: &mut [NeighbourInfo],
    ) -> Result<Looked, StageError> {
        let mut looked = Vec::with_capacity(views.len());
        for (ni, v) in views {
            let sampled = own
                .sampled_hits(&v.depth, self.size(), self.step, self.occlusion)
                .map_err(|e| StageError::item_from("looking this panorama up in another", e))?;
            let labels: Vec<Option<u8>> =
                sampled.hits.iter().map(|hit| hit.map(|i| v.labels[i as usize])).collect();
            let seen = labels.iter().filter(|l| l.is_some()).count();
            if sampled.with_depth > 0 {
                neighbours[*ni].overlap =
                    Some(super::round6(seen as f64 / sampled.with_depth as f64));
            }
            looked.push((*ni as u32, labels));
        }
        Ok(looked)
    }

    /// Decides every mask of the item from its votes: the masks, their labels after, and the
    /// entries of `consensus.json`; counts the decisions in `record`.
    fn decide_masks(
        &self,
        item: &ItemCtx<'_>,
        sem: &[u8],
        inst: &[u16],
        looked: &Looked,
        record: &mut ConsensusRecord,
    ) -> Result<Decided, StageError> {
        let step = self.step.max(1);
        let sw = self.width.div_ceil(step);
        let records = MASKS.read(item)?;
        let masks = decode_masks(&records)?;
        // Each mask's label now: the class under its visible pixels.
        let mut before: Vec<Option<u32>> = vec![None; masks.len()];
        for (i, &id) in inst.iter().enumerate() {
            if id > 0 && before[id as usize - 1].is_none() && sem[i] != 255 {
                before[id as usize - 1] = Some(sem[i] as u32);
            }
        }
        let curated = curated_masks(&item.dir)?;
        let areas: Vec<u64> = masks.iter().map(BitMask::area).collect();
        let mut after = before.clone();
        let mut decided = Vec::new();
        for (k, mask) in masks.iter().enumerate() {
            let mid = records[k].id;
            let (decision, label, tally) = if curated.contains(&mid) {
                (Decision::Curated, before[k], Tally::default())
            } else {
                let tally = self.tally(mask, k, before[k], inst, &areas, looked, (sw, step));
                let (decision, label) = decide(before[k], &tally, &self.thresholds);
                (decision, label, tally)
            };
            match decision {
                Decision::Confirmed => record.confirmed += 1,
                Decision::Relabelled => record.relabelled += 1,
                Decision::Filled => record.filled += 1,
                Decision::Flagged => record.flagged += 1,
                Decision::Unseen => record.unseen += 1,
                Decision::Undecided | Decision::Curated => {}
            }
            after[k] = label;
            if decision != Decision::Undecided {
                let entry = MaskConsensus::new(mid, (before[k], label), decision, tally);
                decided.push(entry);
            }
        }
        Ok(Decided { masks, after, entries: decided })
    }
}

/// The masks of a panorama a curator decided (`curate review`): consensus leaves them alone.
fn curated_masks(dir: &std::path::Path) -> Result<std::collections::BTreeSet<u32>, StageError> {
    Ok(crate::overrides::ItemOverrides::read(dir)
        .map_err(|e| StageError::item_from("reading the item's overrides", e))?
        .map(|ov| ov.masks.keys().copied().collect())
        .unwrap_or_default())
}

/// Gives the pixels no mask labels the class every other panorama that sees them labelled
/// agrees on (one sampled pixel fills its `step × step` block where it is still unlabelled);
/// returns the pixels filled.
fn fill_pixels(
    class_map: &mut [u8],
    looked: &Looked,
    (w, h): (u32, u32),
    (sw, step): (u32, u32),
) -> u64 {
    let mut filled = 0;
    for sy in 0..h.div_ceil(step) {
        for sx in 0..sw {
            let s = (sy * sw + sx) as usize;
            let mut class = None;
            let mut agree = true;
            for (_, l) in looked {
                match (l[s], class) {
                    (None | Some(255), _) => {}
                    (Some(c), None) => class = Some(c),
                    (Some(c), Some(k)) => agree &= c == k,
                }
            }
            let (Some(c), true) = (class, agree) else { continue };
            for y in sy * step..((sy + 1) * step).min(h) {
                for x in sx * step..((sx + 1) * step).min(w) {
                    let i = (y * w + x) as usize;
                    if class_map[i] == 255 {
                        class_map[i] = c;
                        filled += 1;
                    }
                }
            }
        }
    }
    filled
}

impl ConsensusStage {
    /// The votes of mask `k`: over its sampled pixels that show it (a labelled mask: where the
    /// instance map has it; an unlabelled one: where it would show once labelled — no label
    /// there, or only a mask painted under it, a larger one), the labels the other panoramas
    /// see there.
    #[allow(clippy::too_many_arguments)]
    fn tally(
        &self,
        mask: &BitMask,
        k: usize,
        label: Option<u32>,
        inst: &[u16],
        areas: &[u64],
        looked: &Looked,
        (sw, step): (u32, u32),
    ) -> Tally {
        let (w, _) = self.size();
        let mut t = Tally::default();
        for (x, y) in mask.pixels() {
            if x % step != 0 || y % step != 0 {
                continue;
            }
            let i = (y * w + x) as usize;
            let shows = match (label, inst[i] as usize) {
                (Some(_), j) => j == k + 1,
                (None, 0) => true,
                // `compose` paints the larger first (file order on a tie): it lies under k.
                (None, j) => areas[j - 1] > areas[k] || (areas[j - 1] == areas[k] && j - 1 < k),
            };
            if !shows {
                continue;
            }
            let s = ((y / step) * sw + x / step) as usize;
            t.add_pixel(looked.iter().filter_map(|(v, l)| l[s].map(|label| (*v, label))));
        }
        t
    }
}
