//! `curate synth`: deterministic ray-traced indoor rooms rendered to ERP with exact
//! per-pixel ground truth (docs/datasets.md, "The synthetic world"). Test equipment for the whole pipeline.

mod realsee;
mod render;
mod scene;

use std::path::{Path, PathBuf};

use serde::Serialize;

pub use realsee::{DEPTH_SCALE, render_viewpoint, viewpoints};
pub use render::render;
pub use scene::{CLASSES, Scene, generate_scene};

use crate::imageio::{jpeg_rgb, png_gray, png_gray16, png_rgb};
use crate::store::write_atomic;

/// Options of `curate synth`.
#[derive(Debug, Clone)]
pub struct SynthOptions {
    /// Scenes.
    pub scenes: u32,
    /// Panoramas per scene.
    pub panos: u32,
    /// ERP width.
    pub width: u32,
    /// Seed.
    pub seed: u64,
    /// "jpg" or "png".
    pub format: String,
    /// Which folder layout to write.
    pub layout: SynthLayout,
}

/// The folder layout `curate synth` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SynthLayout {
    /// `<scene>/<pano>/rgb.*`, `semantic.png`, `instance.png`, `camera.json`.
    #[default]
    Curate,
    /// Realsee3D's: `<scene>/viewpoints.txt`, `covisibility.txt`,
    /// `viewpoints/<id>/panoImage_<w>.jpg`, `depth_image.png`, `depth_scale.txt`,
    /// `extrinsics.txt`, with the ground truth as `semantic.png` and `instance.png`.
    Realsee3d,
}

/// Why synthesis failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Bad option.
    #[error("{0}")]
    Option(String),
    /// Writing failed.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// Encoding failed.
    #[error(transparent)]
    Image(#[from] crate::imageio::ImageError),
    /// Serialising a JSON file failed.
    #[error("serialising {what}: {source}")]
    Json {
        /// Which file.
        what: &'static str,
        /// Why.
        source: serde_json::Error,
    },
}

fn json_bytes<T: serde::Serialize>(what: &'static str, v: &T) -> Result<Vec<u8>, SynthError> {
    let mut b = serde_json::to_vec_pretty(v).map_err(|source| SynthError::Json { what, source })?;
    b.push(b'\n');
    Ok(b)
}

#[derive(Serialize)]
struct Manifest<'a> {
    generator: &'static str,
    version: &'static str,
    seed: u64,
    width: u32,
    height: u32,
    classes: Vec<ManifestClass>,
    scenes: Vec<ManifestScene<'a>>,
    semantic: &'static str,
    instance: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    layout: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    world_frame: Option<&'static str>,
}

#[derive(Serialize)]
struct ManifestClass {
    id: u8,
    name: &'static str,
    albedo: [f64; 3],
}

#[derive(Serialize)]
struct ManifestScene<'a> {
    id: String,
    room: [f64; 3],
    objects: Vec<ManifestObject<'a>>,
    panoramas: Vec<ManifestPano>,
}

#[derive(Serialize)]
struct ManifestObject<'a> {
    instance: u16,
    class: &'a str,
}

#[derive(Serialize)]
struct ManifestPano {
    id: String,
    camera: [f64; 3],
    #[serde(skip_serializing_if = "Option::is_none")]
    world_from_camera: Option<[[f64; 4]; 4]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    yaw: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    light: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    white_balance: Option<[f64; 3]>,
}

/// Writes `opts.scenes` scenes of `opts.panos` panoramas each into `out`.
pub fn write_dataset(out: &Path, opts: &SynthOptions) -> Result<usize, SynthError> {
    if opts.width < 64 || !opts.width.is_multiple_of(2) {
        return Err(SynthError::Option(format!(
            "--width must be even and at least 64, got {}",
            opts.width
        )));
    }
    if opts.format != "jpg" && opts.format != "png" {
        return Err(SynthError::Option(format!(
            "--format must be jpg or png, got {}",
            opts.format
        )));
    }
    if opts.scenes == 0 || opts.panos == 0 {
        return Err(SynthError::Option("--scenes and --panos must be at least 1".into()));
    }
    // Scenes of an earlier call would mix with these (another seed, more scenes).
    if std::fs::read_dir(out).is_ok_and(|mut d| d.next().is_some()) {
        return Err(SynthError::Option(format!(
            "--out {} exists and is not empty: synth writes a whole dataset; choose a new folder or remove this one",
            out.display()
        )));
    }
    if out.exists() && !out.is_dir() {
        return Err(SynthError::Option(format!("--out {} is a file, not a folder", out.display())));
    }
    let mut manifest = Manifest {
        generator: "curate synth",
        version: crate::store::TOOL_VERSION,
        seed: opts.seed,
        width: opts.width,
        height: opts.width / 2,
        classes: CLASSES
            .iter()
            .map(|c| ManifestClass { id: c.id, name: c.name, albedo: c.albedo })
            .collect(),
        scenes: Vec::new(),
        semantic: "semantic.png: uint8 ScanNet++ top-100 class id, 255 = void",
        instance: "instance.png: uint16 instance id, 0 = none",
        layout: (opts.layout == SynthLayout::Realsee3d).then_some("realsee3d"),
        world_frame: (opts.layout == SynthLayout::Realsee3d).then_some(
            "x right, y down, z forward (the room frame with y flipped: floor at y = 0, ceiling at y = -room[1]); camera in room frame (y up); extrinsics.txt = world_from_camera",
        ),
    };
    let mut count = 0;
    let scenes: Vec<Scene> =
        (0..opts.scenes).map(|s| generate_scene(opts.seed, s, opts.panos)).collect();
    for (index, scene) in scenes.iter().enumerate() {
        let mut ms = ManifestScene {
            id: scene.id.clone(),
            room: scene.room,
            objects: scene
                .objects
                .iter()
                .map(|o| ManifestObject { instance: o.instance, class: o.class.name })
                .collect(),
            panoramas: Vec::new(),
        };
        if opts.layout == SynthLayout::Realsee3d {
            ms.panoramas = realsee::write_scene(out, scene, opts.seed, index as u32, opts.width)?;
            count += ms.panoramas.len();
            manifest.scenes.push(ms);
            continue;
        }
        for (k, cam) in scene.cameras.iter().enumerate() {
            let pano_id = format!("pano_{k:02}");
            let dir: PathBuf = out.join(&scene.id).join(&pano_id);
            let r = render(scene, *cam, opts.width);
            let rgb_bytes = if opts.format == "jpg" {
                jpeg_rgb("rgb", &r.rgb, 92)?
            } else {
                png_rgb("rgb", &r.rgb)?
            };
            write_atomic(&dir.join(format!("rgb.{}", opts.format)), &rgb_bytes)?;
            write_atomic(&dir.join("semantic.png"), &png_gray("semantic", &r.semantic)?)?;
            write_atomic(
                &dir.join("instance.png"),
                &png_gray16("instance", opts.width, opts.width / 2, &r.instance)?,
            )?;
            let cam_json = serde_json::json!({"position": cam, "room": scene.room, "frame": "x right, y up, z forward; room floor at y = 0"});
            write_atomic(&dir.join("camera.json"), &json_bytes("camera.json", &cam_json)?)?;
            ms.panoramas.push(ManifestPano {
                id: pano_id,
                camera: *cam,
                world_from_camera: None,
                yaw: None,
                light: None,
                white_balance: None,
            });
            count += 1;
        }
        manifest.scenes.push(ms);
    }
    write_atomic(&out.join("synth.json"), &json_bytes("synth.json", &manifest)?)?;
    Ok(count)
}
