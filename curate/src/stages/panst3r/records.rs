//! What `panst3r` writes: the crops' label maps (`regions/NN.png`, with component ids in
//! `regions/NN.ids.png`), `regions.json` and its record in `stage.json`.

use serde::{Deserialize, Serialize};

use crate::artifacts::{Artifact, Gray16Png, GrayPng, Json};
use crate::config::RegionMode;
use crate::stage_id::StageId;
use crate::stages::RecordDecl;

/// `panst3r/regions.json`.
pub static REGIONS: Artifact<Json<Regions>> = Artifact::new(StageId::Panst3r, "regions.json");

/// `panst3r/regions/NN.png`: crop `index`'s label map.
pub fn region_map(index: usize) -> Artifact<GrayPng> {
    Artifact::indexed(StageId::Panst3r, format!("regions/{index:02}.png"))
}

/// `panst3r/regions/NN.ids.png`: crop `index`'s component ids (`regions = "components"`).
pub fn region_ids(index: usize) -> Artifact<Gray16Png> {
    Artifact::indexed(StageId::Panst3r, format!("regions/{index:02}.ids.png"))
}

/// The `panst3r` record in `stage.json`.
pub static RECORD: RecordDecl<Panst3rRecord> = RecordDecl::new(StageId::Panst3r);

/// What `panst3r` records per item.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Panst3rRecord {
    /// Regions over all crops.
    pub regions: usize,
    /// Fraction of crop pixels with a label.
    pub labelled_fraction: f64,
    /// Time in the graph.
    pub model_ms: u64,
    /// Time in the panoptic post-processing.
    pub postprocess_ms: u64,
}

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
