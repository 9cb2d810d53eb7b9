//! Depth, validity masks and covisibility where a layout has them (Realsee3D): the cheap
//! checks at discovery, and a panorama's depth map loaded and checked on demand
//! (docs/datasets.md, "Depth and geometry").

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use projection::{DepthView, GeometryError, PixelOrigin, RigidTransform};
use serde::{Deserialize, Serialize};

use super::{Pose, PoseFrame, Record, Skipped};

/// The closest and farthest plausible distances (metres): a depth map whose valid pixels
/// mostly fall outside is taken to have a wrong `depth_scale`.
pub const PLAUSIBLE_DEPTH_M: (f64, f64) = (0.05, 100.0);

/// Which pixel position a dataset's rays go through (serialised form of
/// [`projection::PixelOrigin`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelConvention {
    /// `lon = (ix/w − 0.5)·2π`, `lat = (iy/h − 0.5)·π`, no half-pixel offset (Realsee3D).
    Corner,
    /// Pixel centres, `(ix + 0.5)/w` (curate's own ERP convention).
    Centre,
}

impl From<PixelConvention> for PixelOrigin {
    fn from(c: PixelConvention) -> Self {
        match c {
            PixelConvention::Corner => PixelOrigin::Corner,
            PixelConvention::Centre => PixelOrigin::Centre,
        }
    }
}

/// A panorama's depth, checked at discovery: the files exist, the scale is a positive
/// number, the depth image is 16-bit and the panorama's size or an integer fraction of it,
/// and the pose is rigid. Its pixels are checked by [`load_depth`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Geometry {
    /// The 16-bit depth image (range along the ray; 0 = no depth).
    pub depth: PathBuf,
    /// `metres = value / depth_scale`.
    pub depth_scale: f64,
    /// Depth image width and height (the panorama's, or the panorama's divided by `ratio`).
    pub depth_size: [u32; 2],
    /// Panorama pixels per depth pixel along each axis (1: the same size).
    pub ratio: u32,
    /// The validity mask (255 = valid), where the dataset has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<PathBuf>,
    /// The dataset's pixel convention for its rays.
    pub pixels: PixelConvention,
}

/// A scene's covisibility matrix, rows and columns in `viewpoints` order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneCovisibility {
    /// Dataset name.
    pub dataset: String,
    /// Scene identifier.
    pub scene_id: String,
    /// Viewpoints, in the order of the matrix.
    pub viewpoints: Vec<String>,
    /// N×N, row-major.
    pub matrix: Vec<Vec<f64>>,
    /// The file it came from.
    pub file: PathBuf,
}

/// Why a panorama's depth map cannot be used (it is labelled without geometry).
#[derive(Debug, thiserror::Error)]
pub enum DepthError {
    /// The record has no checked geometry.
    #[error("no depth and pose for this panorama")]
    Absent,
    /// A file could not be read or decoded.
    #[error("{path}: {detail}")]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// Every pixel is 0 (or masked out).
    #[error("{path}: no valid depth (every pixel is 0 or masked out)")]
    Empty {
        /// The depth image.
        path: PathBuf,
    },
    /// Most distances are implausible: the scale is wrong.
    #[error(
        "{path}: the median valid distance is {median_m:.4} m with depth_scale {scale}, outside \
         {lo}–{hi} m; check depth_scale.txt",
        lo = PLAUSIBLE_DEPTH_M.0,
        hi = PLAUSIBLE_DEPTH_M.1
    )]
    Implausible {
        /// The depth image.
        path: PathBuf,
        /// The median distance of the valid pixels.
        median_m: f64,
        /// The scale used.
        scale: f64,
    },
}

/// A depth map in metres with its pose, ready to lift ([`projection::points_in_world_from_depth_map`]).
#[derive(Debug, Clone)]
pub struct DepthMap {
    /// Width in depth pixels.
    pub width: u32,
    /// Height in depth pixels.
    pub height: u32,
    /// Row-major metres; 0 where there is no depth or the mask says invalid.
    pub metres: Vec<f32>,
    /// The pose.
    pub world_from_camera: RigidTransform,
    /// The pixel convention of the rays.
    pub pixels: PixelOrigin,
}

impl DepthMap {
    /// The map as the reprojection reads it.
    pub fn view(&self) -> DepthView<'_> {
        DepthView {
            depth_m: &self.metres,
            width: self.width,
            height: self.height,
            world_from_camera: &self.world_from_camera,
            origin: self.pixels,
        }
    }

    /// Every depth pixel lifted into the world (row-major; `None` where there is no depth).
    pub fn world_points(&self) -> Result<Vec<Option<[f64; 3]>>, GeometryError> {
        projection::points_in_world_from_depth_map(
            &self.metres,
            self.width,
            self.height,
            &self.world_from_camera,
            self.pixels,
        )
    }

    /// The pixel of a `w × h` map (labels, colour) at the centre of depth pixel `k`
    /// (row-major): the sizes may differ by an integer factor.
    pub fn map_pixel(&self, k: u32, w: u32, h: u32) -> (u32, u32) {
        let (dx, dy) = (k % self.width, k / self.width);
        let (x, y) = ((2 * dx + 1) * w / (2 * self.width), (2 * dy + 1) * h / (2 * self.height));
        (x.min(w - 1), y.min(h - 1))
    }

    /// Where every `step`-th pixel (along each axis) of this panorama's `w × h` map lands in
    /// `other`'s map of the same size, through both depths and poses, occlusion-tested against
    /// `other`'s depth ([`SampledHits`]).
    pub fn sampled_hits(
        &self,
        other: &DepthMap,
        (w, h): (u32, u32),
        step: u32,
        occlusion: projection::Occlusion,
    ) -> Result<SampledHits, GeometryError> {
        let step = step.max(1);
        let (sw, sh) = (w.div_ceil(step), h.div_ceil(step));
        // The sampled map pixels fall on every `dstep`-th depth pixel when the sizes allow
        // (the depth as large as the map, or an integer fraction of it); else every depth
        // pixel is looked up.
        let dstep =
            if (step * self.width).is_multiple_of(w) { (step * self.width / w).max(1) } else { 1 };
        let dgrid_w = self.width.div_ceil(dstep);
        let corr =
            projection::corresponding_pixels_every(&self.view(), &other.view(), occlusion, dstep)?;
        let mut hits = Vec::with_capacity((sw * sh) as usize);
        let mut with_depth = 0u64;
        for sy in 0..sh {
            for sx in 0..sw {
                // This map pixel's depth pixel (sizes may differ by an integer factor).
                let (dx, dy) = (sx * step * self.width / w, sy * step * self.height / h);
                let d = self.metres[(dy * self.width + dx) as usize];
                with_depth += u64::from(d.is_finite() && d > 0.0);
                hits.push(corr[((dy / dstep) * dgrid_w + dx / dstep) as usize].map(|k| {
                    let (lx, ly) = other.map_pixel(k, w, h);
                    ly * w + lx
                }));
            }
        }
        Ok(SampledHits { hits, with_depth })
    }
}

/// [`DepthMap::sampled_hits`]: per sampled pixel (row-major over the sampled grid,
/// `ceil(w / step)` per row) the pixel of the other panorama's map that sees it, or `None`.
#[derive(Debug, Clone)]
pub struct SampledHits {
    /// Row-major index into the other panorama's `w × h` map.
    pub hits: Vec<Option<u32>>,
    /// Sampled pixels with depth in this panorama.
    pub with_depth: u64,
}

/// The camera-to-world transform of a pose, refused unless rigid.
pub fn world_from_camera(pose: &Pose) -> Result<RigidTransform, String> {
    let m = &pose.matrix;
    if m.len() < 3 || m.iter().any(|r| r.len() != 4) {
        return Err("the pose is not a 3×4 or 4×4 matrix".into());
    }
    let row = |i: usize| -> [f64; 4] {
        m.get(i).map(|r| [r[0], r[1], r[2], r[3]]).unwrap_or([0.0, 0.0, 0.0, 1.0])
    };
    let t = RigidTransform::from_rows(&[row(0), row(1), row(2), row(3)])
        .map_err(|e| format!("pose {}: {e}", pose.file))?;
    Ok(match pose.frame {
        PoseFrame::CameraToWorld => t,
        PoseFrame::WorldToCamera => t.inverse(),
    })
}

fn read_scale(path: &Path) -> Result<f64, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("not readable: {e}"))?;
    let t = text.trim();
    match t.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("`{t}` is not a positive number")),
    }
}

fn png16_size(path: &Path) -> Result<(u32, u32), String> {
    use image::ImageDecoder;
    let reader = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| format!("not readable: {e}"))?;
    let decoder = reader.into_decoder().map_err(|e| format!("not an image: {e}"))?;
    if decoder.color_type() != image::ColorType::L16 {
        return Err(format!("is {:?}, not a 16-bit one-channel image", decoder.color_type()));
    }
    Ok(decoder.dimensions())
}

/// The integer ratio `pano / depth` when both axes agree on it.
fn size_ratio(pano: (u32, u32), depth: (u32, u32)) -> Option<u32> {
    let (pw, ph) = pano;
    let (dw, dh) = depth;
    if dw == 0 || dh == 0 || !pw.is_multiple_of(dw) || !ph.is_multiple_of(dh) {
        return None;
    }
    (pw / dw == ph / dh).then_some(pw / dw)
}

/// What a Realsee3D viewpoint folder says of its geometry: `Ok(None)` when it has no depth
/// at all (and `depth_expected` is false), `Err` with the reason for a bad one.
pub(super) fn realsee_geometry(
    input: &Path,
    vp_dir: &str,
    rgb: &Path,
    pose: Option<&Pose>,
    set: &BTreeSet<&str>,
    depth_expected: bool,
) -> Result<Option<Geometry>, String> {
    let rel = |name: &str| format!("{vp_dir}/{name}");
    let (depth_rel, scale_rel, mask_rel) =
        (rel("depth_image.png"), rel("depth_scale.txt"), rel("pano_mask.png"));
    let has_depth = set.contains(depth_rel.as_str());
    let has_scale = set.contains(scale_rel.as_str());
    if !has_depth && !has_scale && !depth_expected {
        return Ok(None);
    }
    if !has_depth {
        return Err("no depth_image.png (other viewpoints of the scene have one)".into());
    }
    if !has_scale {
        return Err("depth_image.png has no depth_scale.txt beside it".into());
    }
    let scale = read_scale(&input.join(&scale_rel)).map_err(|e| format!("depth_scale.txt {e}"))?;
    // Even the largest 16-bit value is closer than the closest plausible distance, or one
    // step is farther than the farthest: no depth map could be right with this scale.
    if 65535.0 / scale < PLAUSIBLE_DEPTH_M.0 || 1.0 / scale > PLAUSIBLE_DEPTH_M.1 {
        return Err(format!(
            "depth_scale {scale} gives distances of {:.2e}–{:.2e} m, outside {}–{} m",
            1.0 / scale,
            65535.0 / scale,
            PLAUSIBLE_DEPTH_M.0,
            PLAUSIBLE_DEPTH_M.1
        ));
    }
    let depth_path = input.join(&depth_rel);
    let (dw, dh) = png16_size(&depth_path).map_err(|e| format!("depth_image.png {e}"))?;
    let pano = crate::imageio::oriented_dimensions(rgb)
        .map_err(|e| format!("panorama size not readable: {e}"))?;
    let ratio = size_ratio(pano, (dw, dh)).ok_or_else(|| {
        format!(
            "depth_image.png is {dw}x{dh}, neither the panorama's {}x{} nor an integer fraction of it",
            pano.0, pano.1
        )
    })?;
    let pose = pose.ok_or("depth without a readable extrinsics.txt")?;
    world_from_camera(pose)?;
    let mask = if set.contains(mask_rel.as_str()) {
        let path = input.join(&mask_rel);
        let (mw, mh) = image::image_dimensions(&path)
            .map_err(|e| format!("pano_mask.png not readable: {e}"))?;
        if (mw, mh) != (dw, dh) && (mw, mh) != pano {
            return Err(format!(
                "pano_mask.png is {mw}x{mh}, neither the depth's {dw}x{dh} nor the panorama's {}x{}",
                pano.0, pano.1
            ));
        }
        Some(path)
    } else {
        None
    };
    Ok(Some(Geometry {
        depth: depth_path,
        depth_scale: scale,
        depth_size: [dw, dh],
        ratio,
        mask,
        pixels: PixelConvention::Corner,
    }))
}

/// A scene's `covisibility.txt`: N×N finite numbers, N the number of viewpoints listed in
/// `viewpoints.txt`.
pub(super) fn read_covisibility(path: &Path, listed: &[String]) -> Result<Vec<Vec<f64>>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("not readable: {e}"))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let row: Vec<f64> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|t| !t.is_empty())
            .map(|t| t.parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| format!("line {}: not a row of finite numbers", i + 1))?;
        rows.push(row);
    }
    let n = listed.len();
    if n == 0 {
        return Err("there is no viewpoints.txt to say which viewpoint each row is".into());
    }
    if rows.len() != n || rows.iter().any(|r| r.len() != n) {
        let widths: BTreeSet<usize> = rows.iter().map(Vec::len).collect();
        return Err(format!(
            "{} row(s) of {:?} number(s), but viewpoints.txt lists {n} viewpoint(s): expected {n}×{n}",
            rows.len(),
            widths
        ));
    }
    Ok(rows)
}

/// Checks a record's geometry and returns a skipped-input line when it is bad (the record
/// keeps its panorama, without geometry).
pub(super) fn geometry_or_skip(
    result: Result<Option<Geometry>, String>,
    vp_dir: &Path,
    skipped: &mut Vec<Skipped>,
) -> Option<Geometry> {
    match result {
        Ok(g) => g,
        Err(reason) => {
            skipped.push(Skipped {
                path: vp_dir.to_path_buf(),
                reason: format!("{reason}; the panorama is labelled without geometry"),
            });
            None
        }
    }
}

/// Decodes and checks a record's depth map: the mask applied, not empty, distances
/// plausible. A failure is a per-panorama message; the panorama keeps its labels.
pub fn load_depth(record: &Record) -> Result<DepthMap, DepthError> {
    let (Some(g), Some(pose)) = (record.geometry.as_ref(), record.pose.as_ref()) else {
        return Err(DepthError::Absent);
    };
    let unreadable =
        |path: &Path, detail: String| DepthError::Unreadable { path: path.into(), detail };
    let world_from_camera =
        world_from_camera(pose).map_err(|e| unreadable(Path::new(&pose.file), e))?;
    let img = image::open(&g.depth).map_err(|e| unreadable(&g.depth, e.to_string()))?;
    let img = img.as_luma16().ok_or_else(|| unreadable(&g.depth, "not a 16-bit image".into()))?;
    let (w, h) = img.dimensions();
    if [w, h] != g.depth_size {
        return Err(unreadable(
            &g.depth,
            format!("is {w}x{h} now, was {:?} at discovery", g.depth_size),
        ));
    }
    let mut metres: Vec<f32> =
        img.as_raw().iter().map(|&v| (v as f64 / g.depth_scale) as f32).collect();
    if let Some(mask_path) = &g.mask {
        let mask = image::open(mask_path).map_err(|e| unreadable(mask_path, e.to_string()))?;
        let mask = mask.to_luma8();
        let k = mask.width() / w;
        if k == 0 || mask.width() != w * k || mask.height() != h * k {
            return Err(unreadable(
                mask_path,
                format!(
                    "is {}x{}, not a multiple of the depth's {w}x{h}",
                    mask.width(),
                    mask.height()
                ),
            ));
        }
        for y in 0..h {
            for x in 0..w {
                if mask.get_pixel(x * k, y * k)[0] != 255 {
                    metres[(y * w + x) as usize] = 0.0;
                }
            }
        }
    }
    let mut valid: Vec<f32> = metres.iter().copied().filter(|&m| m > 0.0).collect();
    if valid.is_empty() {
        return Err(DepthError::Empty { path: g.depth.clone() });
    }
    let mid = valid.len() / 2;
    let (_, median, _) = valid.select_nth_unstable_by(mid, f32::total_cmp);
    let median_m = *median as f64;
    if !(PLAUSIBLE_DEPTH_M.0..=PLAUSIBLE_DEPTH_M.1).contains(&median_m) {
        return Err(DepthError::Implausible {
            path: g.depth.clone(),
            median_m,
            scale: g.depth_scale,
        });
    }
    Ok(DepthMap { width: w, height: h, metres, world_from_camera, pixels: g.pixels.into() })
}
