//! ERP → crop sampling: bilinear, longitude wraps, latitude clamps, with precomputed maps.

use rayon::prelude::*;

use crate::erp::Erp;
use crate::error::GeometryError;
use crate::grid::CropGrid;
use crate::image::Image;

/// Fixed-point precision of the bilinear weights: 1/64 px, twice as fine as OpenCV's
/// fixed-point remap maps (1/32 px), and small enough that an RGB pixel interpolates in one
/// `u64` with three 21-bit lanes (255 · 64 · 64 < 2²¹).
const WEIGHT_BITS: u32 = 6;
const WEIGHT_ONE: u32 = 1 << WEIGHT_BITS;

/// Taps of one crop, structure-of-arrays to keep the streamed map small (6 bytes a pixel):
/// the top-left source pixel in an ERP padded with one wrapped column on the right (so the
/// seam needs no special case), and the two weights. Rows clamp by giving the lower row
/// weight zero.
#[derive(Debug, Clone, Default)]
struct CropMap {
    top_left: Vec<u32>,
    /// `wx | wy << 8`, each in `0..=64`.
    weights: Vec<u16>,
}

/// Precomputed bilinear maps from one ERP size to every crop of a grid.
///
/// Building the maps does the trigonometry once; sampling a panorama is then a pure gather,
/// which is what makes 15 crops per panorama cheap at dataset scale.
#[derive(Debug, Clone)]
pub struct CropSampler {
    erp: Erp,
    sizes: Vec<(u32, u32)>,
    maps: Vec<CropMap>,
}

impl CropSampler {
    /// Builds the maps for every crop of `grid` sampling an ERP of size `erp`.
    pub fn new(grid: &CropGrid, erp: Erp) -> Self {
        let (w, h) = (erp.width() as i64, erp.height() as i64);
        let padded = w + 1;
        let maps: Vec<CropMap> = grid
            .crops()
            .par_iter()
            .map(|crop| {
                let n = crop.width as usize * crop.height as usize;
                let mut map =
                    CropMap { top_left: Vec::with_capacity(n), weights: Vec::with_capacity(n) };
                for y in 0..crop.height {
                    for x in 0..crop.width {
                        let ray = crop.ray_in_world_from_pixel(x, y);
                        let (ex, ey) = erp.px_from_ray_in_world(ray);
                        // Pixel centres sit at +0.5: shift to index space before flooring.
                        let (sx, sy) = (ex - 0.5, ey - 0.5);
                        let mut x0 = sx.floor() as i64;
                        let mut y0 = sy.floor() as i64;
                        let mut wx = ((sx - x0 as f64) * WEIGHT_ONE as f64).round() as u32;
                        let mut wy = ((sy - y0 as f64) * WEIGHT_ONE as f64).round() as u32;
                        if wx == WEIGHT_ONE {
                            x0 += 1;
                            wx = 0;
                        }
                        if wy == WEIGHT_ONE {
                            y0 += 1;
                            wy = 0;
                        }
                        let x0 = x0.rem_euclid(w);
                        if y0 < 0 {
                            (y0, wy) = (0, 0);
                        } else if y0 >= h - 1 {
                            (y0, wy) = (h - 1, 0);
                        }
                        map.top_left.push((y0 * padded + x0) as u32);
                        map.weights.push(wx as u16 | (wy as u16) << 8);
                    }
                }
                map
            })
            .collect();
        let sizes = grid.crops().iter().map(|c| (c.width, c.height)).collect();
        Self { erp, sizes, maps }
    }

    /// The ERP size these maps sample from.
    pub fn erp(&self) -> Erp {
        self.erp
    }

    /// Samples every crop from `erp_image`, in grid order.
    pub fn sample<const C: usize>(
        &self,
        erp_image: &Image<C>,
    ) -> Result<Vec<Image<C>>, GeometryError> {
        erp_image.expect_size(self.erp.width(), self.erp.height())?;
        if C == 3 {
            return Ok(with_padded(erp_image.as_raw(), self.erp.width() as usize, |padded| {
                (0..self.maps.len()).into_par_iter().map(|i| self.sample_rgb(padded, i)).collect()
            }));
        }
        Ok((0..self.maps.len()).into_par_iter().map(|i| self.sample_one(erp_image, i)).collect())
    }

    /// Samples crop `index` from `erp_image` (which must have the sampler's ERP size).
    pub fn sample_crop<const C: usize>(
        &self,
        erp_image: &Image<C>,
        index: usize,
    ) -> Result<Image<C>, GeometryError> {
        erp_image.expect_size(self.erp.width(), self.erp.height())?;
        Ok(self.sample_one(erp_image, index))
    }

    fn sample_one<const C: usize>(&self, erp_image: &Image<C>, index: usize) -> Image<C> {
        if C == 3 {
            return with_padded(erp_image.as_raw(), self.erp.width() as usize, |padded| {
                self.sample_rgb(padded, index)
            });
        }
        let (cw, ch) = self.sizes[index];
        let src = erp_image.as_raw();
        let w = self.erp.width() as usize;
        let mut out = vec![0u8; cw as usize * ch as usize * C];
        const HALF: u32 = 1 << (2 * WEIGHT_BITS - 1);
        // Padded index → unpadded byte offset (column w is column 0 again).
        let corner = |padded_index: usize| -> [u8; C] {
            let (row, col) = (padded_index / (w + 1), padded_index % (w + 1));
            let i = (row * w + if col == w { 0 } else { col }) * C;
            let mut p = [0u8; C];
            if let Some(s) = src.get(i..i + C) {
                p.copy_from_slice(s);
            }
            p
        };
        let map = &self.maps[index];
        for ((&tl, &wt), px) in map.top_left.iter().zip(&map.weights).zip(out.chunks_exact_mut(C)) {
            let (wx, wy) = ((wt & 0xFF) as u32, (wt >> 8) as u32);
            let (ix, iy) = (WEIGHT_ONE - wx, WEIGHT_ONE - wy);
            let i = tl as usize;
            let (p00, p01) = (corner(i), corner(i + 1));
            let (p10, p11) =
                if wy == 0 { (p00, p01) } else { (corner(i + w + 1), corner(i + w + 2)) };
            for c in 0..C {
                let top = p00[c] as u32 * ix + p01[c] as u32 * wx;
                let bottom = p10[c] as u32 * ix + p11[c] as u32 * wx;
                px[c] = ((top * iy + bottom * wy + HALF) >> (2 * WEIGHT_BITS)) as u8;
            }
        }
        // The length always matches: the map has one tap per crop pixel.
        Image::from_raw(cw, ch, out).unwrap_or_else(|_| Image::filled(cw, ch, [0; C]))
    }

    /// The RGB fast path: source pixels pre-widened to three 21-bit lanes of a `u64`, so one
    /// bilinear tap is six integer multiplies for all channels at once.
    fn sample_rgb<const C: usize>(&self, padded: &[u64], index: usize) -> Image<C> {
        let (cw, ch) = self.sizes[index];
        let stride = self.erp.width() as usize + 1;
        let mut out = vec![0u8; cw as usize * ch as usize * C];
        const ROUND: u64 = {
            let half = 1u64 << (2 * WEIGHT_BITS - 1);
            half | (half << 21) | (half << 42)
        };
        const SHIFT: u32 = 2 * WEIGHT_BITS;
        let map = &self.maps[index];
        for ((&tl, &wt), px) in map.top_left.iter().zip(&map.weights).zip(out.chunks_exact_mut(C)) {
            let (wx, wy) = ((wt & 0xFF) as u64, (wt >> 8) as u64);
            let (ix, iy) = (WEIGHT_ONE as u64 - wx, WEIGHT_ONE as u64 - wy);
            let i = tl as usize;
            // One bounds check for all four taps; only the last row falls through, and its
            // lower taps have weight zero.
            let (top, bottom) = match padded.get(i..i + stride + 2) {
                Some(q) => (q[0] * ix + q[1] * wx, q[stride] * ix + q[stride + 1] * wx),
                None => {
                    let at = |k: usize| padded.get(k).copied().unwrap_or(0);
                    (at(i) * ix + at(i + 1) * wx, 0)
                }
            };
            let v = top * iy + bottom * wy + ROUND;
            px[0] = (v >> SHIFT) as u8;
            px[1] = (v >> (21 + SHIFT)) as u8;
            px[2] = (v >> (42 + SHIFT)) as u8;
        }
        Image::from_raw(cw, ch, out).unwrap_or_else(|_| Image::filled(cw, ch, [0; C]))
    }
}

/// RGB bytes to one `u64` per pixel with R, G, B in bits 0, 21 and 42, each row followed by
/// a copy of its first pixel so that bilinear taps wrap around the seam without a branch.
fn pad_rgb_into(rgb: &[u8], width: usize, out: &mut Vec<u64>) {
    let width = width.max(1);
    let rows = rgb.len() / (3 * width);
    // Every element is overwritten below; resizing an already large buffer costs nothing.
    out.resize(rows * (width + 1), 0);
    let fill = |(dst, src): (&mut [u64], &[u8])| {
        for (d, p) in dst.iter_mut().zip(src.chunks_exact(3)) {
            *d = p[0] as u64 | (p[1] as u64) << 21 | (p[2] as u64) << 42;
        }
        dst[width] = dst[0];
    };
    if rayon::current_num_threads() > 1 {
        out.par_chunks_mut(width + 1)
            .zip(rgb.par_chunks_exact(width * 3))
            .with_min_len(32)
            .for_each(fill);
    } else {
        out.chunks_mut(width + 1).zip(rgb.chunks_exact(width * 3)).for_each(fill);
    }
}

thread_local! {
    /// Per-thread scratch for the widened panorama: reusing it avoids faulting in 4 MB of
    /// fresh pages for every panorama.
    static LANES: std::cell::RefCell<Vec<u64>> = const { std::cell::RefCell::new(Vec::new()) };
}

fn with_padded<R>(rgb: &[u8], width: usize, f: impl FnOnce(&[u64]) -> R) -> R {
    LANES.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buf) => {
            pad_rgb_into(rgb, width, &mut buf);
            f(&buf)
        }
        // Re-entered on this thread (a nested rayon task): use a private buffer.
        Err(_) => {
            let mut buf = Vec::new();
            pad_rgb_into(rgb, width, &mut buf);
            f(&buf)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridSpec;
    use crate::image::Rgb8;

    /// A 512×256 ERP whose pixel encodes its own column (R = u / 2) and row (B = v).
    fn coordinate_erp(erp: Erp) -> Rgb8 {
        let mut img = Rgb8::filled(erp.width(), erp.height(), [0, 0, 0]);
        for v in 0..erp.height() {
            for u in 0..erp.width() {
                img.set_pixel(u, v, [(u / 2) as u8, 0, v as u8]);
            }
        }
        img
    }

    #[test]
    fn the_crop_centre_of_view_zero_row_one_samples_the_erp_centre() {
        // 5×1 grid so that the crop centre is the view centre on the horizon.
        let spec = GridSpec { rows: 1, ..GridSpec::paper() };
        let grid = CropGrid::new(spec).unwrap();
        let erp = Erp::new(512).unwrap();
        let sampler = CropSampler::new(&grid, erp);
        let crops = sampler.sample(&coordinate_erp(erp)).unwrap();
        // Crop pixel (127, 95) has its centre just left/up of the principal point.
        let p = crops[0].pixel(127, 95);
        // ERP column 255.5 (the centre) encodes as 127.75; row 127.5 as 127.5.
        assert!((127..=128).contains(&p[0]), "column code {}", p[0]);
        assert!((127..=128).contains(&p[2]), "row code {}", p[2]);
        // Up in the crop is up in the ERP.
        assert!(crops[0].pixel(127, 10)[2] < p[2]);
        // Right in the crop is right in the ERP.
        assert!(crops[0].pixel(200, 95)[0] > p[0]);
    }

    #[test]
    fn longitude_wraps_at_the_seam() {
        // A view looking at yaw 180° straddles the seam: its left half samples the right edge.
        let spec =
            GridSpec { views: 2, rows: 1, hfov: Some(120f64.to_radians()), ..GridSpec::paper() };
        let grid = CropGrid::new(spec).unwrap();
        let erp = Erp::new(512).unwrap();
        let mut img = Rgb8::filled(512, 256, [0, 0, 0]);
        for v in 0..256 {
            for u in 0..256 {
                img.set_pixel(u, v, [200, 200, 200]);
            }
        }
        let crops = CropSampler::new(&grid, erp).sample(&img).unwrap();
        let back = &crops[1];
        // Left of centre: longitudes just below +180° (dark right half); right: bright left half.
        assert_eq!(back.pixel(10, 96), [0, 0, 0]);
        assert_eq!(back.pixel(245, 96), [200, 200, 200]);
    }

    #[test]
    fn wrong_erp_size_is_an_error() {
        let grid = CropGrid::new(GridSpec::paper()).unwrap();
        let sampler = CropSampler::new(&grid, Erp::new(256).unwrap());
        assert!(sampler.sample(&Rgb8::filled(512, 256, [0; 3])).is_err());
    }
}
