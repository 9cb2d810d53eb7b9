//! The records of the per-item files that more than their own stage reads: `cameras.json`
//! (`project`), `masks.json` (`sam3`), `regions.json` (`panst3r`), `matches.json` (`match`),
//! `verdicts.jsonl`, `labelled.jsonl` and `summary.json` (`verify`). The artifact catalogue
//! names them, so they stand below the stages (ARCHITECTURE.md, "Layers of `curate`"); each
//! stage re-exports its own.

use serde::{Deserialize, Serialize};
use vlm::{ServerKind, Usage, Verdict};

use crate::config::{Affinity, RegionMode};
use crate::masks::{BitMask, rle};

// `project`

/// `cameras.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cameras {
    /// The working ERP size.
    pub erp: ErpSize,
    /// One entry per crop, in crop order.
    pub crops: Vec<CropCamera>,
}

/// `{"width", "height"}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErpSize {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

/// One crop's camera (docs/geometry.md, "Crop grid").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CropCamera {
    /// `view · rows + row`.
    pub index: u32,
    /// Azimuth view.
    pub view: u32,
    /// Row (0 = high).
    pub row: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Focal x, px.
    pub fx: f64,
    /// Focal y, px.
    pub fy: f64,
    /// Principal point x in the crop frame (pixel centres at +0.5).
    pub cx: f64,
    /// Principal point y in the crop frame.
    pub cy: f64,
    /// Yaw, degrees.
    pub yaw_deg: f64,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// Row-major rotation from camera-frame to world-frame rays.
    pub world_from_camera: [[f64; 3]; 3],
}

// `sam3`

/// One entry of `masks.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaskRecord {
    /// Index in the file.
    pub id: u32,
    /// COCO RLE.
    pub segmentation: Segmentation,
    /// Pixels.
    pub area: u64,
    /// `[x, y, w, h]` of the decoded mask (a mask that wraps the seam spans the full width).
    pub bbox: [u32; 4],
    /// Predicted IoU.
    pub predicted_iou: f64,
    /// Stability score.
    pub stability_score: f64,
    /// The prompt point, ERP pixels.
    pub point: [f64; 2],
    /// Crop window `[x, y, w, h]`.
    pub crop_box: [u32; 4],
    /// Whether the mask crosses the ERP seam (came whole from the rolled pass).
    pub seam: bool,
}

/// `{"size": [h, w], "counts": "..."}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segmentation {
    /// `[height, width]`.
    pub size: [u32; 2],
    /// COCO compressed RLE.
    pub counts: String,
}

impl MaskRecord {
    /// Decodes the mask.
    pub fn decode(&self) -> Result<BitMask, String> {
        rle::decode(&self.segmentation.counts, self.segmentation.size[0], self.segmentation.size[1])
    }
}

// `panst3r`

/// `regions.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Regions {
    /// `class` or `components`.
    pub mode: RegionMode,
    /// Per crop, in crop order.
    pub crops: Vec<CropRegions>,
    /// Per query.
    pub queries: Vec<QueryRecord>,
}

/// Regions of one crop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CropRegions {
    /// Crop index.
    pub index: u32,
    /// Pixels with no label.
    pub void_pixels: u64,
    /// One region per class present (mode "class") or per 8-connected component.
    pub regions: Vec<RegionRecord>,
}

/// One region `(r_i, c_i)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionRecord {
    /// Region id within the crop: class id + 1 in "class" mode, the component-id map value
    /// in "components" mode.
    pub region: u32,
    /// Class id.
    pub class_id: u32,
    /// Class name.
    pub class: String,
    /// Pixels.
    pub pixels: u64,
    /// Best score of the queries that labelled it.
    pub score: f64,
}

/// One query of the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QueryRecord {
    /// Query index.
    pub query: u32,
    /// Best class id.
    pub class_id: u32,
    /// Its name.
    pub class: String,
    /// Best class probability.
    pub score: f64,
    /// Above the score threshold.
    pub kept: bool,
    /// Survived the panoptic rounds.
    pub selected: bool,
    /// Pixels assigned over all crops.
    pub area: u64,
}

// `matching`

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

// `verify`

/// One line of `verdicts.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerdictRecord {
    /// Mask id.
    pub mask: u32,
    /// Class name asked about.
    pub label: String,
    /// Class id.
    pub label_id: u32,
    /// correct, incorrect, unparsed or failed.
    pub verdict: Verdict,
    /// Whether the mask is dropped from the verified map.
    pub removed: bool,
    /// The model's full reply.
    pub reply: String,
    /// Reasoning the server returned separately.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reasoning: Option<String>,
    /// `finish_reason` of the last reply.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finish_reason: Option<String>,
    /// Model name.
    pub model: String,
    /// Milliseconds from the first attempt to the answer (when it was asked).
    pub latency_ms: u64,
    /// HTTP attempts (when it was asked).
    pub attempts: u32,
    /// Whether the constrained follow-up was needed.
    pub followup: bool,
    /// Taken from the verdict cache (not asked in this run).
    pub cached: bool,
    /// The crop, relative to the item directory.
    pub crop: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Tokens the server reported (when it was asked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub usage: Option<Usage>,
    /// The server profile that answered (when it was asked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub server: Option<ServerKind>,
    /// The class question asked after an Incorrect verdict (`on_incorrect = "relabel"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relabel: Option<ClassAnswer>,
}

/// The class question about one mask and its answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassAnswer {
    /// The options offered, "none of these" last.
    pub candidates: Vec<String>,
    /// The option chosen (`None`: the request failed or named no option).
    pub chosen: Option<String>,
    /// The class id the mask now has (`None`: removed).
    pub label_id: Option<u32>,
    /// The model's reply.
    pub reply: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// One line of `labelled.jsonl` (`verify.label_unlabelled`): an unlabelled mask asked the
/// class question.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelledRecord {
    /// Mask id.
    pub mask: u32,
    /// The question and its answer.
    #[serde(flatten)]
    pub answer: ClassAnswer,
    /// The crop, relative to the item directory.
    pub crop: String,
}

/// `summary.json`: the item's verdict counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerifySummary {
    /// Requests that failed (the masks are kept; a rerun asks again).
    pub failed: u64,
    /// Masks kept.
    pub kept: u64,
    /// Masks removed.
    pub removed: u64,
    /// Replies without a verdict.
    pub unparsed: u64,
    /// Masks judged Incorrect that took another class (`on_incorrect = "relabel"`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub relabelled: u64,
    /// Masks judged Incorrect whose class question chose their own label: kept as they were.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub reconfirmed: u64,
    /// Unlabelled masks that took a class (`label_unlabelled`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub newly_labelled: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}
