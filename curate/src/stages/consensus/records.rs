//! What `consensus` writes: the consensus label and instance maps, `consensus.json` (the other
//! panoramas used, each mask's votes and decision) and its record in `stage.json`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::shared::{SharedEntry, SharedOutcome};
use super::votes::{Decision, Tally};
use crate::artifacts::{Artifact, Gray16Png, GrayPng, Json};
use crate::stage_id::StageId;
use crate::stages::RecordDecl;

/// `consensus/consensus.json`: the other panoramas used and, per mask, its votes and decision.
pub static CONSENSUS: Artifact<Json<ConsensusFile>> =
    Artifact::new(StageId::Consensus, "consensus.json");
/// `consensus/semantic_consensus.png`.
pub static SEMANTIC_CONSENSUS: Artifact<GrayPng> =
    Artifact::new(StageId::Consensus, "semantic_consensus.png");
/// `consensus/instances_consensus.png` (mask index + 1, as `match` writes it).
pub static INSTANCES_CONSENSUS: Artifact<Gray16Png> =
    Artifact::new(StageId::Consensus, "instances_consensus.png");

/// The `consensus` record in `stage.json`.
pub static RECORD: RecordDecl<ConsensusRecord> = RecordDecl::new(StageId::Consensus);

/// What `consensus` records per item (numbers, summed over the run).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ConsensusRecord {
    /// Other panoramas of the scene whose labels were looked up.
    pub neighbours: u64,
    /// Other panoramas of the scene that could not be used (no labels, no depth).
    pub neighbours_skipped: u64,
    /// 1 when this panorama has no usable depth and pose (its labels pass unchanged).
    pub without_geometry: u64,
    /// Masks confirmed.
    pub confirmed: u64,
    /// Masks given another class.
    pub relabelled: u64,
    /// Unlabelled masks given a class.
    pub filled: u64,
    /// Masks the views disagree with but agree on nothing else (label kept).
    pub flagged: u64,
    /// Masks too little seen by the other views (unchanged).
    pub unseen: u64,
    /// Pixels outside any labelled mask given the class the other views agree on
    /// (`consensus.fill_pixels`).
    pub filled_pixels: u64,
    /// Masks that took another panorama's verdict (`verify.share_across_views`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub shared: u64,
    /// Of those, the ones removed by it.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub shared_removed: u64,
    /// Of those, the ones whose verdict could not be found (label kept).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub shared_unresolved: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl ConsensusRecord {
    /// Counts what the shared masks became.
    pub(super) fn count_shared(&mut self, shared: &[SharedEntry]) {
        self.shared = shared.len() as u64;
        let count = |o| shared.iter().filter(|e| e.outcome == o).count() as u64;
        self.shared_removed = count(SharedOutcome::Removed);
        self.shared_unresolved = count(SharedOutcome::Unresolved);
    }
}

/// `consensus.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConsensusFile {
    /// Why this panorama's labels passed unchanged, when they did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub passed_unchanged: Option<String>,
    /// The other panoramas of the scene.
    pub neighbours: Vec<NeighbourInfo>,
    /// The masks that took another panorama's verdict (`verify.share_across_views`), applied
    /// before the votes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shared: Vec<SharedEntry>,
    /// One entry per mask with a decision other than `undecided`, in `masks.json` order.
    pub masks: Vec<MaskConsensus>,
}

impl ConsensusFile {
    /// The file of a panorama whose labels pass unchanged, saying why.
    pub(super) fn unchanged(
        why: String,
        neighbours: Vec<NeighbourInfo>,
        shared: Vec<SharedEntry>,
    ) -> Self {
        Self { passed_unchanged: Some(why), neighbours, shared, masks: Vec::new() }
    }
}

/// One other panorama of the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NeighbourInfo {
    /// Its image folder name.
    pub image: String,
    /// Whether its labels were looked up.
    pub used: bool,
    /// Why not, when not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
    /// Of this panorama's pixels with depth, the share it sees (sampled pixels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overlap: Option<f64>,
}

/// One mask's consensus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaskConsensus {
    /// The mask id (`masks.json`).
    pub mask: u32,
    /// Its class before (`None`: unlabelled).
    pub before: Option<u32>,
    /// Its class after.
    pub after: Option<u32>,
    /// What was decided.
    pub decision: Decision,
    /// Its votes: the fields of [`Tally`], written inline (not `serde(flatten)`, with which
    /// the maps' integer keys would not read back).
    pub sampled: u64,
    /// See [`Tally::seen`].
    pub seen: u64,
    /// See [`Tally::votes`].
    pub votes: BTreeMap<u32, u64>,
    /// See [`Tally::by_view`].
    pub by_view: BTreeMap<u32, BTreeMap<u32, u64>>,
}

impl MaskConsensus {
    /// One mask's entry from its decision and votes.
    pub(super) fn new(
        mask: u32,
        (before, after): (Option<u32>, Option<u32>),
        decision: Decision,
        tally: Tally,
    ) -> Self {
        let Tally { sampled, seen, votes, by_view } = tally;
        Self { mask, before, after, decision, sampled, seen, votes, by_view }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn consensus_json_reads_back_as_written() {
        let mut tally = Tally::default();
        tally.add_pixel([(0, 3), (1, 3), (1, 255)].into_iter());
        tally.add_pixel([(1, 7)].into_iter());
        let file = ConsensusFile {
            passed_unchanged: None,
            neighbours: vec![NeighbourInfo {
                image: "1".into(),
                used: true,
                skipped: None,
                overlap: Some(0.5),
            }],
            shared: Vec::new(),
            masks: vec![MaskConsensus::new(4, (Some(3), Some(3)), Decision::Confirmed, tally)],
        };
        let text = serde_json::to_string_pretty(&file).unwrap();
        assert!(text.contains("\"by_view\""), "the votes are inline: {text}");
        let back: ConsensusFile = serde_json::from_str(&text).unwrap();
        assert_eq!(back, file);
    }
}
