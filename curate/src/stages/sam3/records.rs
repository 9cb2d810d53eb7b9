//! What `sam3` writes: `masks.json` (one [`MaskRecord`] per mask, COCO RLE) and its record in
//! `stage.json`.

use serde::{Deserialize, Serialize};

use crate::artifacts::{Artifact, Json};
use crate::masks::{BitMask, rle};
use crate::stage_id::StageId;
use crate::stages::RecordDecl;

/// `sam3/masks.json`.
pub static MASKS: Artifact<Json<Vec<MaskRecord>>> = Artifact::new(StageId::Sam3, "masks.json");

/// The `sam3` record in `stage.json`.
pub static RECORD: RecordDecl<Sam3Record> = RecordDecl::new(StageId::Sam3);

/// What `sam3` records per item.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sam3Record {
    /// Masks written.
    pub masks: usize,
    /// Of those, masks crossing the seam.
    pub seam_masks: usize,
    /// Masks the direct pass found before the seam merge.
    pub direct_pass_masks: usize,
    /// Time in the vision encoder.
    pub encoder_ms: u64,
    /// Time in the decoder.
    pub decoder_ms: u64,
    /// Time in the generator's own work.
    pub postprocess_ms: u64,
}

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
