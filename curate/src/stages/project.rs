//! Stage `project`: ERP → the crop grid's perspective crops and `cameras.json`.

use serde::{Deserialize, Serialize};

use super::{ItemCtx, LoadError, StageError, StageId, StageRun, StageSpec, Stats, to_json};
use crate::artifacts;
use crate::config::{Config, ErpConfig, ProjectionConfig};
use crate::imageio::png_rgb;
pub use crate::records::{Cameras, CropCamera, ErpSize};
use crate::store::StageWriter;
use projection::{CropGrid, CropSampler, Erp, PinholeCrop};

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

/// What decides the crops: the working size and the grid.
#[derive(Debug, Clone, Serialize)]
struct ProjectParams {
    erp: ErpConfig,
    projection: ProjectionConfig,
}

/// What `project` records per item (`stage.json` `stats`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProjectRecord {
    /// Crops written.
    pub crops: usize,
    /// Source panorama width on disk.
    pub source_width: u32,
    /// Source panorama height on disk.
    pub source_height: u32,
}

/// The `project` stage's spec.
pub fn spec(config: &Config) -> Result<StageSpec, LoadError> {
    let params = ProjectParams { erp: config.erp.clone(), projection: config.projection.clone() };
    Ok(StageSpec::new(StageId::Project, params, |p, _| {
        let stage = ProjectStage::new(&p.erp, &p.projection).map_err(LoadError::Config)?;
        Ok(Box::new(stage) as Box<dyn StageRun>)
    })?
    .with_source())
}

/// The `project` stage, holding the grid and its precomputed sampling maps.
pub struct ProjectStage {
    grid: CropGrid,
    sampler: CropSampler,
}

impl ProjectStage {
    /// Builds the grid and maps (once per run).
    pub fn new(erp: &ErpConfig, projection: &ProjectionConfig) -> Result<Self, String> {
        let grid = CropGrid::new(projection.grid_spec()).map_err(|e| format!("projection: {e}"))?;
        let erp = Erp::new(erp.width).map_err(|e| format!("erp.width: {e}"))?;
        let sampler = CropSampler::new(&grid, erp);
        Ok(Self { grid, sampler })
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

impl StageRun for ProjectStage {
    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Stats, StageError> {
        let erp = item.erp()?;
        let crops = self
            .sampler
            .sample(&erp.rgb)
            .map_err(|e| StageError::item_from("sampling crops", e))?;
        for (i, crop) in crops.iter().enumerate() {
            let a = artifacts::crop(i);
            out.write(a.rel(), &png_rgb(a.rel(), crop)?)?;
        }
        out.write(artifacts::CAMERAS.rel(), &to_json(&self.cameras())?)?;
        Stats::of(&ProjectRecord {
            crops: crops.len(),
            source_width: erp.source_width,
            source_height: erp.source_height,
        })
    }
}
