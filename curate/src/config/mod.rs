//! The TOML configuration: canonical keys (each set and explained in `configs/paper.toml`), `--set` overrides, validation
//! with errors that name the offending key.

mod error;
mod load;
mod modes;
mod validate;
mod verify;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use error::ConfigError;
pub use modes::{
    Affinity, AnswerMode, ExportFormat, ImageFormat, OnDisagreement, OnIncorrect, Provider,
    RegionMode, SamplingPreset, Seam, Server, Unparsed,
};
pub use verify::VerifyConfig;

/// `[erp]`: the working panorama size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ErpConfig {
    /// Working width; height = width / 2.
    pub width: u32,
}

impl Default for ErpConfig {
    fn default() -> Self {
        Self { width: 1024 }
    }
}

/// `[input]`: which source images are accepted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InputConfig {
    /// Narrowest source panorama accepted, in pixels (smaller ones would be upscaled into
    /// invented labels).
    pub min_width: u32,
}

impl Default for InputConfig {
    fn default() -> Self {
        Self { min_width: 512 }
    }
}

/// `[projection]`: the crop grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectionConfig {
    /// Azimuth views.
    pub views: u32,
    /// Rows per view.
    pub rows: u32,
    /// Crop width.
    pub crop_width: u32,
    /// Crop height.
    pub crop_height: u32,
    /// Horizontal overlap between views, px.
    pub overlap_h: u32,
    /// Vertical overlap between rows, px.
    pub overlap_v: u32,
    /// Explicit horizontal field of view in degrees (overrides the focal derivation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<f64>,
}

impl Default for ProjectionConfig {
    fn default() -> Self {
        Self {
            views: 5,
            rows: 3,
            crop_width: 256,
            crop_height: 192,
            overlap_h: 85,
            overlap_v: 64,
            fov_deg: None,
        }
    }
}

impl ProjectionConfig {
    /// The grid parameters in the geometry crate's terms (radians inside).
    pub fn grid_spec(&self) -> projection::GridSpec {
        projection::GridSpec {
            views: self.views,
            rows: self.rows,
            crop_width: self.crop_width,
            crop_height: self.crop_height,
            overlap_h: self.overlap_h,
            overlap_v: self.overlap_v,
            hfov: self.fov_deg.map(f64::to_radians),
        }
    }
}

/// `[sam3]`: the automatic mask generator on the SAM3 tracker graphs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Sam3Config {
    /// Run SAM3 at all; `false` (or `--no-sam3`) exports the raw splatted PanSt3R map.
    pub enabled: bool,
    /// `vision_encoder.onnx`.
    pub encoder: PathBuf,
    /// `prompt_encoder_mask_decoder.onnx`.
    pub decoder: PathBuf,
    /// The generator's parameters (the same `[sam3]` table; they decide the masks, while
    /// the model files join the fingerprint by content hash).
    #[serde(flatten)]
    pub generator: Sam3Generator,
}

impl Default for Sam3Config {
    fn default() -> Self {
        Self {
            enabled: true,
            encoder: PathBuf::from("models/sam3/vision_encoder.onnx"),
            decoder: PathBuf::from("models/sam3/prompt_encoder_mask_decoder.onnx"),
            generator: Sam3Generator::default(),
        }
    }
}

/// The keys of `[sam3]` that decide the masks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Sam3Generator {
    /// Grid points along x.
    pub points_per_side: u32,
    /// Grid points along y; 0 = same as x (a 2:1 grid such as 32×16 is allowed).
    pub points_per_side_y: u32,
    /// Prompts per decoder call.
    pub points_per_batch: u32,
    /// Keep masks whose predicted IoU is strictly above this.
    pub pred_iou_thresh: f64,
    /// Keep masks whose stability score is at least this.
    pub stability_score_thresh: f64,
    /// Logit offset of the stability score.
    pub stability_score_offset: f64,
    /// Mask logit threshold.
    pub mask_threshold: f64,
    /// Box NMS IoU threshold.
    pub box_nms_thresh: f64,
    /// Extra crop layers of the generator (0 = whole image only).
    pub crop_n_layers: u32,
    /// NMS threshold across crop layers.
    pub crop_nms_thresh: f64,
    /// Overlap ratio of crop-layer windows.
    pub crop_overlap_ratio: f64,
    /// Point-grid downscale per crop layer.
    pub crop_n_points_downscale_factor: u32,
    /// Remove islands and fill holes smaller than this (pixels at the ERP working size).
    pub min_mask_region_area: u32,
    /// Fill holes of at most this many cells in the 288² low-resolution logits before
    /// scoring (SAM3's image predictor: 256; 0 = off, as SAM2's generator by default).
    pub max_hole_area: u32,
    /// Clear specks of at most this many low-resolution cells before scoring (SAM3's
    /// image predictor: 0 = off).
    pub max_sprinkle_area: u32,
    /// Drop a prompt's masks when its object-score logit is at or below this. Unset (the
    /// default): no gate, as upstream's image mode (only the video tracker gates, at 0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub object_score_thresh: Option<f64>,
    /// Panorama seam handling: `roll` runs a second pass rolled by W/2 and merges, `none` does not.
    pub seam: Seam,
}

impl Default for Sam3Generator {
    fn default() -> Self {
        Self {
            points_per_side: 32,
            points_per_side_y: 0,
            points_per_batch: 64,
            pred_iou_thresh: 0.8,
            stability_score_thresh: 0.95,
            stability_score_offset: 1.0,
            mask_threshold: 0.0,
            box_nms_thresh: 0.7,
            crop_n_layers: 0,
            crop_nms_thresh: 0.7,
            crop_overlap_ratio: 512.0 / 1500.0,
            crop_n_points_downscale_factor: 1,
            min_mask_region_area: 0,
            max_hole_area: 256,
            max_sprinkle_area: 0,
            object_score_thresh: None,
            seam: Seam::Roll,
        }
    }
}

/// `[panst3r]`: coarse semantic labels on the crops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Panst3rConfig {
    /// The exported graph.
    pub model: PathBuf,
    /// `.npy` [C,768] SigLIP text embeddings; empty when baked into the graph.
    pub class_embeddings: PathBuf,
    /// Keep queries whose best class probability is above this.
    pub score_thresh: f64,
    /// `class` (one region per class per crop, the paper) or `components`.
    pub regions: RegionMode,
    /// Pixel assignment threshold of the panoptic inference.
    pub mask_threshold: f64,
    /// A query survives if its assigned area is at least this fraction of its area.
    pub overlap_threshold: f64,
    /// Iterations of the panoptic inference.
    pub iterations: u32,
    /// Crop upsampling before the graph: 1 = the crops as they are (192×256, the paper's),
    /// 2 = bilinearly to twice the size (384×512, the input size of the released "512"
    /// checkpoints); 0 = what the graph's fixed input shape says (1 for a dynamic one).
    pub input_scale: u32,
}

impl Default for Panst3rConfig {
    fn default() -> Self {
        Self {
            model: PathBuf::from("models/panst3r/panst3r.onnx"),
            class_embeddings: PathBuf::new(),
            score_thresh: 0.1,
            regions: RegionMode::Class,
            mask_threshold: 0.25,
            overlap_threshold: 0.5,
            iterations: 2,
            input_scale: 0,
        }
    }
}

/// `[match]`: shape–label matching.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatchConfig {
    /// τ: a match is valid when IoU is strictly greater.
    pub iou_threshold: f64,
    /// `merged` or `per-crop`.
    pub affinity: Affinity,
    /// Merge same-class regions of different crops at this agreement in the shared footprint.
    pub merge_overlap: f64,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self { iou_threshold: 0.7, affinity: Affinity::Merged, merge_overlap: 0.5 }
    }
}

/// `[consensus]`: the panoramas of a scene checking each other through depth and poses
/// (docs/consensus.md). Off by default: the paper labels each panorama alone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConsensusConfig {
    /// Run the stage (after `verify`, or after `match` without the verifier).
    pub enabled: bool,
    /// Every `sample_step`-th pixel of a mask along each axis casts a vote.
    pub sample_step: u32,
    /// A vote counts where the other panorama's depth agrees with the point's range to
    /// within `occlusion_abs_m + occlusion_rel · range`.
    pub occlusion_abs_m: f64,
    /// See `occlusion_abs_m`.
    pub occlusion_rel: f64,
    /// A mask is decided only when at least this share of its sampled pixels was seen by
    /// another panorama with a label there.
    pub min_seen: f64,
    /// A mask's label is confirmed when at least this share of its votes agree with it (or
    /// when one other panorama's majority there is its label).
    pub confirm: f64,
    /// `flag` (keep the label) or `relabel` (take the class the other views agree on).
    pub on_disagreement: OnDisagreement,
    /// A mask takes another class when at least this share of its votes name that class…
    pub relabel: f64,
    /// … and at least this many other panoramas each see that class as their majority there.
    pub relabel_views: u32,
    /// Unlabelled masks take a class when at least `relabel` of their votes name it.
    pub fill_unlabelled: bool,
    /// Pixels still unlabelled after that take the class every other panorama that sees them
    /// labelled agrees on.
    pub fill_pixels: bool,
    /// The voxel edge of the scene point clouds `scenes/<dataset>/<scene>/points.ply`, metres
    /// (0: every pixel with depth). Not a parameter of the stage: the clouds are written after
    /// the run.
    pub voxel_m: f64,
}

impl Default for ConsensusConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            sample_step: 2,
            occlusion_abs_m: 0.05,
            occlusion_rel: 0.02,
            min_seen: 0.2,
            confirm: 0.5,
            on_disagreement: OnDisagreement::Flag,
            relabel: 0.6,
            relabel_views: 2,
            fill_unlabelled: true,
            fill_pixels: true,
            voxel_m: 0.05,
        }
    }
}

/// `[runtime]`: ONNX Runtime.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// Path to `libonnxruntime`; empty = `ORT_DYLIB_PATH`, then discovery.
    pub onnxruntime: PathBuf,
    /// Execution providers in order of preference.
    pub providers: Vec<Provider>,
    /// Intra-op threads per session; 0 = ONNX Runtime's default.
    pub intra_threads: u32,
    /// Images processed in parallel; 0 = number of CPUs.
    pub jobs: u32,
    /// A store of finished stage results shared with other work directories by fingerprint
    /// (hard links); empty = none. `curate ablate` sets it for its settings.
    pub share_dir: PathBuf,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            onnxruntime: PathBuf::new(),
            providers: vec![Provider::Cpu],
            intra_threads: 0,
            jobs: 0,
            share_dir: PathBuf::new(),
        }
    }
}

/// `[export]`: training labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExportConfig {
    /// `semantic` or `panoptic`.
    pub format: ExportFormat,
    /// Also write colour previews to `labels-color/<dataset>/<scene>/<image>.png`.
    pub color_preview: bool,
    /// Upsample labels (nearest) to the source resolution.
    pub original_size: bool,
}

impl Default for ExportConfig {
    fn default() -> Self {
        Self { format: ExportFormat::Semantic, color_preview: false, original_size: false }
    }
}

/// `[audit]`: the report of `curate audit` (nothing here changes a stage's result).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AuditConfig {
    /// Masks per list page.
    pub page_size: u32,
    /// How many of the masks the verifier kept are shown, drawn at random.
    pub kept_sample: u32,
    /// Seed of that draw (the same seed shows the same masks).
    pub seed: u64,
    /// Longest side of the mask crops shown, pixels.
    pub crop_side: u32,
}

impl Default for AuditConfig {
    fn default() -> Self {
        Self { page_size: 100, kept_sample: 200, seed: 0, crop_side: 320 }
    }
}

/// `[vocabulary]`: the class list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VocabularyConfig {
    /// A text file with one class name per line; empty = the built-in ScanNet++ top-100.
    pub classes: PathBuf,
}

impl Default for VocabularyConfig {
    fn default() -> Self {
        Self { classes: PathBuf::new() }
    }
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[erp]`
    pub erp: ErpConfig,
    /// `[input]`
    pub input: InputConfig,
    /// `[projection]`
    pub projection: ProjectionConfig,
    /// `[sam3]`
    pub sam3: Sam3Config,
    /// `[panst3r]`
    pub panst3r: Panst3rConfig,
    /// `[match]`
    #[serde(rename = "match")]
    pub matching: MatchConfig,
    /// `[verify]`
    pub verify: VerifyConfig,
    /// `[consensus]`
    pub consensus: ConsensusConfig,
    /// `[runtime]`
    pub runtime: RuntimeConfig,
    /// `[export]`
    pub export: ExportConfig,
    /// `[vocabulary]`
    pub vocabulary: VocabularyConfig,
    /// `[audit]`
    pub audit: AuditConfig,
}

#[cfg(test)]
mod tests;
