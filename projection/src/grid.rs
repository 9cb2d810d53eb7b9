//! The crop grid: azimuth views × rows of pinhole crops, with the focal length derived
//! from the horizontal overlap (docs/geometry.md, "Crop grid").

use std::f64::consts::{FRAC_PI_2, TAU};

use crate::camera::{PinholeCrop, world_from_camera_yaw_pitch};
use crate::error::GeometryError;

/// Parameters of a crop grid, as in the `[projection]` config table.
#[derive(Debug, Clone, PartialEq)]
pub struct GridSpec {
    /// Number of azimuth views (yaw `k · 360° / views`, yaw 0 = ERP centre).
    pub views: u32,
    /// Rows of crops per view (0 = high).
    pub rows: u32,
    /// Crop width `c_w` in pixels (also the view width).
    pub crop_width: u32,
    /// Crop height `c_h` in pixels.
    pub crop_height: u32,
    /// Horizontal overlap `o_h` between neighbouring views, pixels on the horizon.
    pub overlap_h: u32,
    /// Vertical overlap `o_v` between neighbouring rows, pixels.
    pub overlap_v: u32,
    /// Horizontal field of view in radians; overrides the focal-length derivation.
    pub hfov: Option<f64>,
}

impl GridSpec {
    /// The paper's 5×3 grid: 256×192 crops, `o_h` 85, `o_v` 64.
    pub fn paper() -> Self {
        Self {
            views: 5,
            rows: 3,
            crop_width: 256,
            crop_height: 192,
            overlap_h: 85,
            overlap_v: 64,
            hfov: None,
        }
    }

    /// Height of one view: `rows · c_h − (rows − 1) · o_v`.
    pub fn view_height(&self) -> u32 {
        self.rows * self.crop_height - (self.rows - 1) * self.overlap_v
    }

    fn validate(&self) -> Result<(), GeometryError> {
        let bad = |reason: String| Err(GeometryError::InvalidGrid { reason });
        if self.views < 2 {
            return bad(format!("views must be at least 2, got {}", self.views));
        }
        if self.views > 64 {
            return bad(format!("views must be at most 64, got {}", self.views));
        }
        if self.rows < 1 || self.rows > 16 {
            return bad(format!("rows must be between 1 and 16, got {}", self.rows));
        }
        if self.crop_width < 8
            || self.crop_height < 8
            || self.crop_width > 4096
            || self.crop_height > 4096
        {
            return bad(format!(
                "crop size must be between 8 and 4096 px per side, got {}x{}",
                self.crop_width, self.crop_height
            ));
        }
        if self.rows > 1 && self.overlap_v >= self.crop_height {
            return bad(format!(
                "overlap_v ({}) must be smaller than crop_height ({})",
                self.overlap_v, self.crop_height
            ));
        }
        if self.overlap_h >= self.crop_width {
            return bad(format!(
                "overlap_h ({}) must be smaller than crop_width ({})",
                self.overlap_h, self.crop_width
            ));
        }
        if let Some(fov) = self.hfov
            && !(fov > 0.0 && fov < std::f64::consts::PI)
        {
            return bad(format!("fov must be between 0° and 180°, got {:.3}°", fov.to_degrees()));
        }
        Ok(())
    }
}

/// Overlap in pixels on the horizon between neighbouring views of width `view_width`
/// spaced `360°/views` apart, for focal length `f`: `W_p/2 − f·tan(Δ − θ)`, θ = atan(W_p/2f).
pub fn overlap_from_focal(view_width: u32, views: u32, focal: f64) -> f64 {
    let half = view_width as f64 / 2.0;
    let theta = (half / focal).atan();
    let delta = TAU / views as f64;
    half - focal * (delta - theta).tan()
}

/// The focal length that gives `overlap_px` of horizontal overlap (bisection on the half
/// field of view, over which the overlap is monotonic).
pub fn focal_from_overlap(
    view_width: u32,
    views: u32,
    overlap_px: f64,
) -> Result<f64, GeometryError> {
    if views < 3 {
        return Err(GeometryError::InvalidGrid {
            reason: format!(
                "with {views} views no pinhole camera reaches its neighbour; set an explicit fov_deg"
            ),
        });
    }
    let half = view_width as f64 / 2.0;
    let delta = TAU / views as f64;
    // θ must keep Δ − θ inside (−π/2, π/2) so the tangent is finite and monotonic.
    let eps = 1e-9;
    let mut lo = (delta - FRAC_PI_2).max(0.0) + eps;
    let mut hi = FRAC_PI_2 - eps;
    let overlap_at = |theta: f64| {
        let f = half / theta.tan();
        half - f * (delta - theta).tan()
    };
    let (min_px, max_px) = (overlap_at(lo), overlap_at(hi));
    let unreachable = GeometryError::UnreachableOverlap {
        overlap_px,
        views,
        view_width,
        min_px: min_px.max(-1e9),
        max_px: max_px.min(1e9),
    };
    if !(overlap_px > min_px && overlap_px < max_px) {
        return Err(unreachable);
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if overlap_at(mid) < overlap_px {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(half / (0.5 * (lo + hi)).tan())
}

/// A validated grid of pinhole crops, view-major: crop `index = view · rows + row`.
#[derive(Debug, Clone, PartialEq)]
pub struct CropGrid {
    spec: GridSpec,
    focal: f64,
    crops: Vec<PinholeCrop>,
}

impl CropGrid {
    /// Builds the grid, deriving the focal length from `overlap_h` unless `hfov` is set.
    pub fn new(spec: GridSpec) -> Result<Self, GeometryError> {
        spec.validate()?;
        let view_width = spec.crop_width;
        let view_height = spec.view_height();
        let focal = match spec.hfov {
            Some(fov) => view_width as f64 / 2.0 / (fov / 2.0).tan(),
            None => focal_from_overlap(view_width, spec.views, spec.overlap_h as f64)?,
        };
        let mut crops = Vec::with_capacity((spec.views * spec.rows) as usize);
        for view in 0..spec.views {
            let yaw = TAU * view as f64 / spec.views as f64;
            let world_from_camera = world_from_camera_yaw_pitch(yaw, 0.0);
            for row in 0..spec.rows {
                let top = row * (spec.crop_height - spec.overlap_v);
                crops.push(PinholeCrop {
                    index: view * spec.rows + row,
                    view,
                    row,
                    width: spec.crop_width,
                    height: spec.crop_height,
                    fx: focal,
                    fy: focal,
                    cx: view_width as f64 / 2.0,
                    cy: view_height as f64 / 2.0 - top as f64,
                    yaw,
                    pitch: 0.0,
                    world_from_camera,
                });
            }
        }
        Ok(Self { spec, focal, crops })
    }

    /// The parameters this grid was built from.
    pub fn spec(&self) -> &GridSpec {
        &self.spec
    }

    /// Focal length in pixels (shared by all crops).
    pub fn focal(&self) -> f64 {
        self.focal
    }

    /// The crops, view-major.
    pub fn crops(&self) -> &[PinholeCrop] {
        &self.crops
    }

    /// Horizontal field of view of a view, radians.
    pub fn hfov(&self) -> f64 {
        2.0 * (self.spec.crop_width as f64 / 2.0 / self.focal).atan()
    }

    /// Vertical field of view of a whole view (all rows), radians.
    pub fn view_vfov(&self) -> f64 {
        2.0 * (self.spec.view_height() as f64 / 2.0 / self.focal).atan()
    }

    /// Vertical field of view of one crop, radians.
    pub fn crop_vfov(&self) -> f64 {
        2.0 * (self.spec.crop_height as f64 / 2.0 / self.focal).atan()
    }

    /// Overlap on the horizon actually produced by the focal length, pixels.
    pub fn achieved_overlap_h(&self) -> f64 {
        overlap_from_focal(self.spec.crop_width, self.spec.views, self.focal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_grid_focal_is_107_px_and_fov_about_100_degrees() {
        let grid = CropGrid::new(GridSpec::paper()).unwrap();
        assert!((grid.focal() - 107.0).abs() < 0.1, "f = {}", grid.focal());
        assert!((grid.hfov().to_degrees() - 100.0).abs() < 0.5);
        assert_eq!(grid.spec().view_height(), 448);
        assert_eq!(grid.crops().len(), 15);
        let c0 = &grid.crops()[0];
        assert_eq!((c0.cx, c0.cy), (128.0, 224.0));
        assert_eq!(grid.crops()[1].cy, 96.0);
        assert_eq!(grid.crops()[2].cy, -32.0);
        assert_eq!(grid.crops()[3].view, 1);
        assert!((grid.crops()[3].yaw.to_degrees() - 72.0).abs() < 1e-9);
        assert!((grid.achieved_overlap_h() - 85.0).abs() < 1e-6);
    }

    #[test]
    fn four_views_with_82_px_overlap_give_about_77_px() {
        let f = focal_from_overlap(256, 4, 82.0).unwrap();
        assert!((f - 77.0).abs() < 0.5, "f = {f}");
    }

    #[test]
    fn all_eight_ablation_grids_build() {
        let grids = [
            (4, 2, 256, 256, 82, 96),
            (4, 3, 256, 192, 82, 64),
            (4, 4, 256, 160, 82, 64),
            (4, 5, 256, 144, 82, 64),
            (5, 2, 256, 256, 85, 96),
            (5, 3, 256, 192, 85, 64),
            (5, 4, 256, 160, 85, 64),
            (5, 5, 256, 144, 85, 64),
        ];
        for (views, rows, w, h, oh, ov) in grids {
            let spec = GridSpec {
                views,
                rows,
                crop_width: w,
                crop_height: h,
                overlap_h: oh,
                overlap_v: ov,
                hfov: None,
            };
            let grid = CropGrid::new(spec).unwrap();
            assert_eq!(grid.crops().len() as u32, views * rows);
            assert!((grid.achieved_overlap_h() - oh as f64).abs() < 1e-6);
        }
    }

    #[test]
    fn explicit_fov_overrides_the_derivation() {
        let spec = GridSpec { hfov: Some(90f64.to_radians()), ..GridSpec::paper() };
        let grid = CropGrid::new(spec).unwrap();
        assert!((grid.focal() - 128.0).abs() < 1e-9);
    }

    #[test]
    fn impossible_overlaps_are_refused_with_the_reachable_range() {
        let spec = GridSpec { overlap_h: 255, ..GridSpec::paper() };
        let err = CropGrid::new(spec).unwrap_err();
        assert!(matches!(
            err,
            GeometryError::InvalidGrid { .. } | GeometryError::UnreachableOverlap { .. }
        ));
        let err = focal_from_overlap(256, 5, 200.0).unwrap_err();
        assert!(err.to_string().contains("achievable"), "{err}");
    }

    #[test]
    fn overlap_is_monotonic_in_focal() {
        let mut last = f64::INFINITY;
        for f in [60.0, 80.0, 100.0, 107.0, 120.0, 150.0] {
            let o = overlap_from_focal(256, 5, f);
            assert!(o < last);
            last = o;
        }
    }
}
