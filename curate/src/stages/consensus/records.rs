//! What `consensus` writes: the consensus label and instance maps, `consensus.json` (the other
//! panoramas used, each mask's votes and decision) and its record in `stage.json`.

use serde::{Deserialize, Serialize};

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
}

/// `consensus.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConsensusFile {
    /// Why this panorama's labels passed unchanged, when they did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub passed_unchanged: Option<String>,
    /// The other panoramas of the scene.
    pub neighbours: Vec<NeighbourInfo>,
    /// One entry per mask with a decision other than `undecided`, in `masks.json` order.
    pub masks: Vec<MaskConsensus>,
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
    /// Its votes.
    #[serde(flatten)]
    pub tally: Tally,
}
