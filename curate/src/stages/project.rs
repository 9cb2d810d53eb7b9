//! Stage `project`: ERP → the crop grid's perspective crops and `cameras.json`.

use serde::{Deserialize, Serialize};

use super::{ItemCtx, LoadError, RecordDecl, Recorded, StageError, StageId, StageRun, StageSpec};
use crate::artifacts::{Artifact, Json, RgbImage};
use crate::config::{Config, ErpConfig, ProjectionConfig};
use crate::store::StageWriter;
use projection::{CropGrid, CropSampler, Erp, PinholeCrop};

/// `project/cameras.json`.
pub static CAMERAS: Artifact<Json<Cameras>> = Artifact::new(StageId::Project, "cameras.json");

/// `project/crops/NN.png`.
pub fn crop(index: usize) -> Artifact<RgbImage> {
    Artifact::indexed(StageId::Project, format!("crops/{index:02}.png"))
}

/// The `project` record in `stage.json`.
pub static RECORD: RecordDecl<ProjectRecord> = RecordDecl::new(StageId::Project);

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
    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Recorded, StageError> {
        let erp = item.erp()?;
        let crops = self
            .sampler
            .sample(&erp.rgb)
            .map_err(|e| StageError::item_from("sampling crops", e))?;
        for (i, crop) in crops.iter().enumerate() {
            out.put(&self::crop(i), crop)?;
        }
        out.put(&CAMERAS, &self.cameras())?;
        Ok(RECORD.record(&ProjectRecord {
            crops: crops.len(),
            source_width: erp.source_width,
            source_height: erp.source_height,
        })?)
    }
}
