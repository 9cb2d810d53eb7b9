//! Stage `project`: ERP → the crop grid's perspective crops and `cameras.json`.

use serde::{Deserialize, Serialize};

use super::{ItemCtx, Stage, StageError, StageId, Stats, to_json};
use crate::config::Config;
use crate::imageio::png_rgb;
use crate::store::StageWriter;
use projection::{CropGrid, CropSampler, Erp, PinholeCrop};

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

/// One crop's camera, as in SPEC section 2.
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

impl From<&PinholeCrop> for CropCamera {
    fn from(c: &PinholeCrop) -> Self {
        Self {
            index: c.index,
            view: c.view,
            row: c.row,
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            yaw_deg: round9(c.yaw.to_degrees()),
            pitch_deg: round9(c.pitch.to_degrees()),
            world_from_camera: c.world_from_camera.0.map(|r| r.map(round12)),
        }
    }
}

fn round9(v: f64) -> f64 {
    (v * 1e9).round() / 1e9
}

fn round12(v: f64) -> f64 {
    let r = (v * 1e12).round() / 1e12;
    if r == 0.0 { 0.0 } else { r }
}

/// File name of crop `index`.
pub fn crop_name(index: usize) -> String {
    format!("crops/{index:02}.png")
}

/// The `project` stage, holding the grid and its precomputed sampling maps.
pub struct ProjectStage {
    grid: CropGrid,
    sampler: CropSampler,
    params: serde_json::Value,
}

impl ProjectStage {
    /// Builds the grid and maps from the config (once per run).
    pub fn new(config: &Config) -> Result<Self, String> {
        let grid =
            CropGrid::new(config.projection.grid_spec()).map_err(|e| format!("projection: {e}"))?;
        let erp = Erp::new(config.erp.width).map_err(|e| format!("erp.width: {e}"))?;
        let sampler = CropSampler::new(&grid, erp);
        let params = serde_json::json!({ "erp": config.erp, "projection": config.projection });
        Ok(Self { grid, sampler, params })
    }

    /// The crop grid.
    pub fn grid(&self) -> &CropGrid {
        &self.grid
    }

    /// `cameras.json` of this grid.
    pub fn cameras(&self) -> Cameras {
        let erp = self.sampler.erp();
        Cameras {
            erp: ErpSize { width: erp.width(), height: erp.height() },
            crops: self.grid.crops().iter().map(CropCamera::from).collect(),
        }
    }
}

impl Stage for ProjectStage {
    fn id(&self) -> StageId {
        StageId::Project
    }

    fn params(&self) -> serde_json::Value {
        self.params.clone()
    }

    fn upstream(&self) -> Vec<StageId> {
        Vec::new()
    }

    fn uses_source(&self) -> bool {
        true
    }

    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Stats, StageError> {
        let erp = item.erp()?;
        let crops = self.sampler.sample(&erp.rgb).map_err(|e| StageError::Item(e.to_string()))?;
        for (i, crop) in crops.iter().enumerate() {
            let name = crop_name(i);
            let bytes = png_rgb(&name, crop)?;
            out.write(&name, &bytes)?;
        }
        out.write("cameras.json", &to_json(&self.cameras()))?;
        let mut stats = Stats::new();
        stats.insert("crops".into(), crops.len().into());
        stats.insert("source_width".into(), erp.source_width.into());
        stats.insert("source_height".into(), erp.source_height.into());
        Ok(stats)
    }
}
