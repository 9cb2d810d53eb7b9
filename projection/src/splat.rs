//! Crop → ERP splatting by inverse mapping, crop footprints on the ERP, and coverage.

use rayon::prelude::*;

use crate::erp::Erp;
use crate::error::GeometryError;
use crate::grid::CropGrid;
use crate::image::Gray8;
use crate::math::dot;

/// The ERP pixels one crop sees, each with the crop pixel it maps to (nearest).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Footprint {
    /// ERP pixel indices `v · W + u`, strictly increasing.
    pub erp_pixels: Vec<u32>,
    /// For each ERP pixel, the crop pixel index `y · c_w + x` it takes its value from.
    pub crop_pixels: Vec<u32>,
}

impl Footprint {
    /// Number of ERP pixels in the footprint.
    pub fn len(&self) -> usize {
        self.erp_pixels.len()
    }

    /// True when the crop sees no ERP pixel.
    pub fn is_empty(&self) -> bool {
        self.erp_pixels.is_empty()
    }
}

/// How much of the sphere a crop grid sees.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    /// Fraction of ERP pixels inside at least one footprint.
    pub pixel_fraction: f64,
    /// Fraction of the sphere's solid angle inside at least one footprint.
    pub solid_angle_fraction: f64,
    /// Highest latitude (radians) below which every ERP row is fully covered.
    pub full_rows_up_to: f64,
    /// Lowest latitude (radians) above which every ERP row is fully covered.
    pub full_rows_down_to: f64,
    /// Fraction of ERP pixels seen by two or more crops.
    pub overlap_fraction: f64,
}

/// One ERP row's hits `(crop, erp pixel, crop pixel)` and its nearest-crop column.
type RowHits = (Vec<(u8, u32, u32)>, Vec<u8>);

/// Footprints of every crop of a grid on one ERP size.
#[derive(Debug, Clone)]
pub struct SplatMap {
    erp: Erp,
    crop_sizes: Vec<(u32, u32)>,
    footprints: Vec<Footprint>,
    /// Per ERP pixel: the crop whose centre ray is angularly nearest among those that see
    /// it, or `u8::MAX` when none does.
    nearest_crop: Vec<u8>,
}

impl SplatMap {
    /// Computes every footprint by projecting each ERP pixel's ray into each crop.
    pub fn new(grid: &CropGrid, erp: Erp) -> Self {
        let crops = grid.crops();
        let centres: Vec<_> = crops.iter().map(|c| c.centre_ray_in_world()).collect();
        let width = erp.width();
        // Per ERP row, the (crop, crop pixel) hits of each pixel, then regrouped per crop.
        let rows: Vec<RowHits> = (0..erp.height())
            .into_par_iter()
            .map(|v| {
                let mut hits = Vec::new();
                let mut nearest = vec![u8::MAX; width as usize];
                for u in 0..width {
                    let ray = erp.ray_in_world_from_pixel(u, v);
                    let mut best = (f64::NEG_INFINITY, u8::MAX);
                    for (k, crop) in crops.iter().enumerate() {
                        if let Ok((x, y)) = crop.pixel_from_ray_in_world(ray) {
                            let erp_index = v * width + u;
                            hits.push((k as u8, erp_index, y * crop.width + x));
                            let cos = dot(ray, centres[k]);
                            if cos > best.0 {
                                best = (cos, k as u8);
                            }
                        }
                    }
                    nearest[u as usize] = best.1;
                }
                (hits, nearest)
            })
            .collect();
        let mut footprints = vec![Footprint::default(); crops.len()];
        let mut nearest_crop = Vec::with_capacity(erp.len());
        for (hits, nearest) in rows {
            for (k, erp_index, crop_index) in hits {
                footprints[k as usize].erp_pixels.push(erp_index);
                footprints[k as usize].crop_pixels.push(crop_index);
            }
            nearest_crop.extend(nearest);
        }
        let crop_sizes = crops.iter().map(|c| (c.width, c.height)).collect();
        Self { erp, crop_sizes, footprints, nearest_crop }
    }

    /// The ERP size of this map.
    pub fn erp(&self) -> Erp {
        self.erp
    }

    /// Number of crops.
    pub fn len(&self) -> usize {
        self.footprints.len()
    }

    /// True for a grid without crops (never built by [`CropGrid`]).
    pub fn is_empty(&self) -> bool {
        self.footprints.is_empty()
    }

    /// The footprint of crop `index`.
    pub fn footprint(&self, index: usize) -> &Footprint {
        &self.footprints[index]
    }

    /// Per ERP pixel, the crop whose centre is nearest among those that see it
    /// (`u8::MAX` = seen by none).
    pub fn nearest_crop(&self) -> &[u8] {
        &self.nearest_crop
    }

    /// Splats a crop label map onto a full ERP label map; pixels outside the footprint
    /// get `fill`.
    pub fn splat(
        &self,
        index: usize,
        crop_labels: &Gray8,
        fill: u8,
    ) -> Result<Gray8, GeometryError> {
        let (cw, ch) = self.crop_sizes[index];
        crop_labels.expect_size(cw, ch)?;
        let mut out = Gray8::filled(self.erp.width(), self.erp.height(), [fill]);
        let src = crop_labels.as_raw();
        let dst = out.as_raw_mut();
        let fp = &self.footprints[index];
        for (&e, &c) in fp.erp_pixels.iter().zip(&fp.crop_pixels) {
            dst[e as usize] = src[c as usize];
        }
        Ok(out)
    }

    /// Splats every crop's labels, where crops overlap taking the crop whose centre is
    /// nearest; pixels no crop sees get `fill`.
    pub fn splat_nearest(&self, crop_labels: &[Gray8], fill: u8) -> Result<Gray8, GeometryError> {
        for (k, labels) in crop_labels.iter().enumerate() {
            let (cw, ch) = self.crop_sizes[k];
            labels.expect_size(cw, ch)?;
        }
        let mut out = Gray8::filled(self.erp.width(), self.erp.height(), [fill]);
        let dst = out.as_raw_mut();
        for (k, fp) in self.footprints.iter().enumerate() {
            let src = crop_labels[k].as_raw();
            for (&e, &c) in fp.erp_pixels.iter().zip(&fp.crop_pixels) {
                if self.nearest_crop[e as usize] as usize == k {
                    dst[e as usize] = src[c as usize];
                }
            }
        }
        Ok(out)
    }

    /// Coverage statistics of the grid on this ERP.
    pub fn coverage(&self) -> Coverage {
        let (w, h) = (self.erp.width() as usize, self.erp.height() as usize);
        let mut count = vec![0u8; self.erp.len()];
        for fp in &self.footprints {
            for &e in &fp.erp_pixels {
                count[e as usize] = count[e as usize].saturating_add(1);
            }
        }
        let covered = count.iter().filter(|&&c| c > 0).count();
        let overlapped = count.iter().filter(|&&c| c > 1).count();
        let mut solid = 0.0;
        let mut full_row = vec![false; h];
        for v in 0..h {
            let row = &count[v * w..(v + 1) * w];
            let n = row.iter().filter(|&&c| c > 0).count();
            solid += n as f64 * self.erp.pixel_solid_angle(v as u32);
            full_row[v] = n == w;
        }
        // Walk out from the equator while rows stay fully covered.
        let mid = h / 2;
        let mut top = mid;
        while top > 0 && full_row[top - 1] {
            top -= 1;
        }
        let mut bottom = mid;
        while bottom < h && full_row[bottom] {
            bottom += 1;
        }
        let (_, lat_top) = self.erp.lonlat_from_px(0.0, top as f64);
        let (_, lat_bottom) = self.erp.lonlat_from_px(0.0, bottom as f64);
        Coverage {
            pixel_fraction: covered as f64 / count.len() as f64,
            solid_angle_fraction: solid / (4.0 * std::f64::consts::PI),
            full_rows_up_to: lat_top,
            full_rows_down_to: lat_bottom,
            overlap_fraction: overlapped as f64 / count.len() as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridSpec;

    fn paper_map(width: u32) -> (CropGrid, SplatMap) {
        let grid = CropGrid::new(GridSpec::paper()).unwrap();
        let map = SplatMap::new(&grid, Erp::new(width).unwrap());
        (grid, map)
    }

    #[test]
    fn paper_grid_leaves_the_poles_beyond_about_64_degrees_unseen() {
        let (_, map) = paper_map(512);
        let cov = map.coverage();
        assert!(cov.full_rows_up_to.to_degrees() > 55.0 && cov.full_rows_up_to.to_degrees() < 70.0);
        assert!(cov.full_rows_down_to.to_degrees() < -55.0);
        assert!(cov.pixel_fraction > 0.6 && cov.pixel_fraction < 0.9, "{cov:?}");
        // The top row is never seen.
        assert!(map.nearest_crop()[..512].iter().all(|&k| k == u8::MAX));
    }

    #[test]
    fn splat_is_hole_free_inside_the_footprint() {
        let (_, map) = paper_map(512);
        let labels = Gray8::filled(256, 192, [7]);
        let out = map.splat(4, &labels, 255).unwrap();
        let fp = map.footprint(4);
        assert_eq!(out.as_raw().iter().filter(|&&v| v == 7).count(), fp.len());
        // Every footprint row is a contiguous run of columns (modulo the seam): no holes.
        let w = 512usize;
        for v in 0..256usize {
            let row: Vec<bool> = (0..w).map(|u| out.as_raw()[v * w + u] == 7).collect();
            let transitions = (0..w).filter(|&u| row[u] != row[(u + 1) % w]).count();
            assert!(transitions <= 2, "row {v} has {transitions} transitions");
        }
    }

    #[test]
    fn nearest_splat_uses_each_crops_labels_where_it_is_nearest() {
        let (grid, map) = paper_map(512);
        let crops: Vec<Gray8> =
            grid.crops().iter().map(|c| Gray8::filled(256, 192, [c.index as u8])).collect();
        let out = map.splat_nearest(&crops, 255).unwrap();
        for (e, &k) in map.nearest_crop().iter().enumerate() {
            assert_eq!(out.as_raw()[e], k);
        }
        // The ERP centre on the horizon belongs to view 0's middle row.
        assert_eq!(out.pixel(256, 128), [1]);
    }
}
