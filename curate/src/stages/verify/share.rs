//! `verify.share_across_views`: one verdict per 3D object. A labelled mask that another
//! panorama of its scene shows as the same object — most of its pixels seen there, through
//! both depths and poses, fall on one mask with the same label — and shows larger (more
//! visible pixels; the earlier folder name on a tie) is not asked: `shared.json` names that
//! mask, and `consensus` gives it that mask's verdict (docs/consensus.md, "Shared verdicts").
//! The test runs both ways — most of the other mask's pixels seen here fall on this one too —
//! so a mask that is only part of the other (a chair on the table the other view merged it
//! with) keeps its own question. The largest view of an object asks.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::VerifyStage;
use crate::artifacts::{Artifact, Json};
use crate::datasets::{DepthMap, load_depth};
use crate::stage_id::StageId;
use crate::stages::matching::{INSTANCES_MATCHED, MATCHES, Matches};
use crate::stages::{ItemCtx, Sibling, StageError, round6};
use crate::workdir::{read_item, scene_siblings};

/// `verify/shared.json` (`share_across_views`): the masks that take another panorama's
/// verdict, and every mask's class in the verified map.
pub static SHARED: Artifact<Json<SharedFile>> = Artifact::new(StageId::Verify, "shared.json");

/// `shared.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SharedFile {
    /// Every mask's class in the verified map (`masks.json` order; `None`: unlabelled), the
    /// shared ones with their matched class: what `consensus` recomposes the map from once it
    /// has given them their verdicts.
    pub labels: Vec<Option<u32>>,
    /// The masks that take another panorama's verdict.
    pub masks: Vec<SharedMask>,
}

/// A mask that takes another panorama's verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SharedMask {
    /// Mask id in this panorama.
    pub mask: u32,
    /// Its matched class id (the other mask's too).
    pub label_id: u32,
    /// The other panorama (its folder name in the scene).
    pub from_image: String,
    /// The other panorama's mask whose verdict it takes.
    pub from_mask: u32,
    /// Share of the mask's sampled pixels the other panorama sees.
    pub seen: f64,
    /// Share of those that fall on the other mask.
    pub overlap: f64,
    /// The other way: share of the other mask's sampled pixels seen here that fall on this
    /// mask.
    pub overlap_back: f64,
}

/// What decides which masks share (in the stage's fingerprint when sharing is on).
#[derive(Debug, Clone, Serialize)]
pub(super) struct ShareParams {
    pub(super) overlap: f64,
    pub(super) min_seen: f64,
    pub(super) step: u32,
    pub(super) occlusion_abs_m: f64,
    pub(super) occlusion_rel: f64,
}

/// Another panorama's matched masks, as sharing reads them.
struct Other {
    name: String,
    depth: DepthMap,
    matches: Matches,
    instances: Vec<u16>,
}

impl VerifyStage {
    /// The item's labelled masks (by index) that take another panorama's verdict; none
    /// without sharing, without depth, or where no other panorama can be read.
    pub(super) fn shared_masks(
        &self,
        item: &ItemCtx<'_>,
        matches: &Matches,
        (w, h): (u32, u32),
    ) -> Result<BTreeMap<usize, SharedMask>, StageError> {
        let mut shared = BTreeMap::new();
        let Some(p) = &self.p.share else { return Ok(shared) };
        let Ok(own) = load_depth(item.record) else { return Ok(shared) };
        let own_name = item.dir.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let instances = INSTANCES_MATCHED.read(item, w, h)?;
        let occlusion = projection::Occlusion { abs_m: p.occlusion_abs_m, rel: p.occlusion_rel };
        let step = p.step.max(1);
        let own_area = areas(&instances, matches.masks.len());
        // Per mask, the other panorama's mask it takes the verdict of, and that mask's rank.
        let mut best: BTreeMap<usize, ((u64, std::cmp::Reverse<String>), SharedMask)> =
            BTreeMap::new();
        for (name, dir) in scene_siblings(&item.dir) {
            let Some(other) = other(Sibling { name, dir }, (w, h)) else { continue };
            let their_area = areas(&other.instances, other.matches.masks.len());
            let look = |from: &DepthMap, to: &DepthMap| {
                from.sampled_hits(to, (w, h), step, occlusion)
                    .map(|s| s.hits)
                    .map_err(|e| StageError::item_from("looking this panorama up in another", e))
            };
            let own_side = Side { instances: &instances, matches };
            let other_side = Side { instances: &other.instances, matches: &other.matches };
            let forward = overlaps(&own_side, &other_side, &look(&own, &other.depth)?, (w, step));
            let mut candidates = Vec::new();
            for (k, (total, seen, on)) in forward {
                // The mask there with the most pixels (the first on a tie).
                let Some((n, hits_on)) =
                    on.into_iter().fold(None, |best: Option<(usize, u64)>, (n, c)| match best {
                        Some((_, b)) if b >= c => best,
                        _ => Some((n, c)),
                    })
                else {
                    continue;
                };
                let seen_share = seen as f64 / total as f64;
                let overlap = hits_on as f64 / seen as f64;
                if seen_share >= p.min_seen && overlap >= p.overlap {
                    candidates.push((k, n, seen_share, overlap));
                }
            }
            if candidates.is_empty() {
                continue;
            }
            // The other way: the other mask's pixels seen here, and those on this mask.
            let back = overlaps(&other_side, &own_side, &look(&other.depth, &own)?, (w, step));
            for (k, n, seen_share, overlap) in candidates {
                let Some((_, seen_back, on_back)) = back.get(&n).filter(|c| c.1 > 0) else {
                    continue;
                };
                let overlap_back = on_back.get(&k).copied().unwrap_or(0) as f64 / *seen_back as f64;
                if overlap_back < p.overlap {
                    continue;
                }
                // The larger view of the object asks (the earlier panorama on a tie), and of
                // several, the largest.
                let rank = (their_area[n], std::cmp::Reverse(other.name.clone()));
                if rank <= (own_area[k], std::cmp::Reverse(own_name.to_string()))
                    || best.get(&k).is_some_and(|(r, _)| *r >= rank)
                {
                    continue;
                }
                let label_id = matches.masks[k].label.unwrap_or_default();
                best.insert(
                    k,
                    (
                        rank,
                        SharedMask {
                            mask: matches.masks[k].mask,
                            label_id,
                            from_image: other.name.clone(),
                            from_mask: other.matches.masks[n].mask,
                            seen: round6(seen_share),
                            overlap: round6(overlap),
                            overlap_back: round6(overlap_back),
                        },
                    ),
                );
            }
        }
        shared.extend(best.into_iter().map(|(k, (_, m))| (k, m)));
        Ok(shared)
    }
}

/// One panorama's matched masks: its instance map (mask index + 1) and their labels.
struct Side<'a> {
    instances: &'a [u16],
    matches: &'a Matches,
}

/// For the labelled masks of `from` (by index), over the sampled pixels that show them: how
/// many there are, how many `to` sees, and per mask of `to` with the same label how many fall
/// on it (`hits` from [`DepthMap::sampled_hits`]).
fn overlaps(
    from: &Side<'_>,
    to: &Side<'_>,
    hits: &[Option<u32>],
    (w, step): (u32, u32),
) -> BTreeMap<usize, (u64, u64, BTreeMap<usize, u64>)> {
    let sw = w.div_ceil(step);
    let label = |side: &Side<'_>, id: u16| {
        (id > 0).then(|| side.matches.masks.get(id as usize - 1).and_then(|m| m.label)).flatten()
    };
    let mut count: BTreeMap<usize, (u64, u64, BTreeMap<usize, u64>)> = BTreeMap::new();
    for (s, hit) in hits.iter().enumerate() {
        let (sx, sy) = (s as u32 % sw * step, s as u32 / sw * step);
        let id = from.instances[(sy * w + sx) as usize];
        let Some(class) = label(from, id) else { continue };
        let c = count.entry(id as usize - 1).or_default();
        c.0 += 1;
        let Some(j) = hit else { continue };
        c.1 += 1;
        let n = to.instances[*j as usize];
        if label(to, n) == Some(class) {
            *c.2.entry(n as usize - 1).or_default() += 1;
        }
    }
    count
}

/// Visible pixels per mask in an instance map (mask index + 1).
fn areas(instances: &[u16], masks: usize) -> Vec<u64> {
    let mut a = vec![0u64; masks];
    for &id in instances {
        if id > 0 && (id as usize) <= masks {
            a[id as usize - 1] += 1;
        }
    }
    a
}

/// Another panorama's depth and matched masks, or `None` where they cannot be read (its
/// masks are then not shared with: what can be read is recorded, so the rule is
/// deterministic).
fn other(s: Sibling, (w, h): (u32, u32)) -> Option<Other> {
    let record = read_item(&s.dir)?;
    let depth = load_depth(&record).ok()?;
    let matches = MATCHES.read(&s).ok()?;
    let instances = INSTANCES_MATCHED.read(&s, w, h).ok()?;
    Some(Other { name: s.name, depth, matches, instances })
}
