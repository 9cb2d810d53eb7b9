//! What `match` writes: the raw splatted map, the matched label and instance maps,
//! `matches.json` and its record in `stage.json`.

use serde::{Deserialize, Serialize};

use crate::artifacts::{Artifact, Gray16Png, GrayPng, Json};
use crate::config::Affinity;
use crate::stage_id::StageId;
use crate::stages::RecordDecl;

/// `match/matches.json`.
pub static MATCHES: Artifact<Json<Matches>> = Artifact::new(StageId::Match, "matches.json");
/// `match/semantic_raw.png`: the splatted PanSt3R labels alone.
pub static SEMANTIC_RAW: Artifact<GrayPng> = Artifact::new(StageId::Match, "semantic_raw.png");
/// `match/semantic_matched.png`.
pub static SEMANTIC_MATCHED: Artifact<GrayPng> =
    Artifact::new(StageId::Match, "semantic_matched.png");
/// `match/instances_matched.png`.
pub static INSTANCES_MATCHED: Artifact<Gray16Png> =
    Artifact::new(StageId::Match, "instances_matched.png");

/// The `match` record in `stage.json`.
pub static RECORD: RecordDecl<MatchRecord> = RecordDecl::new(StageId::Match);

/// What `match` records per item (the mask counts only when SAM3 ran).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchRecord {
    /// Fraction of ERP pixels the raw splatted map labels.
    pub raw_labelled_fraction: f64,
    /// SAM3 masks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub masks: Option<usize>,
    /// Masks that got a label.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labelled_masks: Option<usize>,
    /// Masks without a valid match.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unlabelled_masks: Option<usize>,
    /// Crop regions splatted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub regions: Option<usize>,
    /// Regions after merging across crops.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub merged_regions: Option<usize>,
    /// Fraction of ERP pixels the matched map labels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matched_labelled_fraction: Option<f64>,
}

/// `matches.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Matches {
    /// `merged` or `per-crop`.
    pub affinity: Affinity,
    /// τ.
    pub iou_threshold: f64,
    /// The regions masks were matched against.
    pub regions: Vec<RegionInfo>,
    /// One entry per SAM3 mask, in `masks.json` order.
    pub masks: Vec<MaskInfo>,
}

/// A region of `matches.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionInfo {
    /// Region index.
    pub id: u32,
    /// Class id.
    pub class_id: u32,
    /// Class name.
    pub class: String,
    /// `[crop, region]` pairs it is made of.
    pub members: Vec<[u32; 2]>,
    /// ERP pixels.
    pub pixels: u64,
}

/// A mask of `matches.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaskInfo {
    /// Mask id in `masks.json`.
    pub mask: u32,
    /// Class id of the best valid match, or null.
    pub label: Option<u32>,
    /// Its name.
    pub class: Option<String>,
    /// Best IoU over all regions.
    pub best_iou: f64,
    /// Regions of the label's class with IoU > τ.
    pub matched_regions: Vec<u32>,
    /// Best IoU of another class.
    pub second: Option<SecondBest>,
    /// Pixels.
    pub area: u64,
}

/// Second-best class of a mask.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SecondBest {
    /// Class id.
    pub class_id: u32,
    /// Class name.
    pub class: String,
    /// IoU.
    pub iou: f64,
}
