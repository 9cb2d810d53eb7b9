//! Interleaved 8-bit image buffers and the area-filter resize used for input normalisation.

use crate::error::GeometryError;

/// An interleaved 8-bit image with `C` channels, row-major.
#[derive(Clone, PartialEq, Eq)]
pub struct Image<const C: usize> {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

/// An RGB image.
pub type Rgb8 = Image<3>;
/// A single-channel image (grey levels or label ids).
pub type Gray8 = Image<1>;

impl<const C: usize> std::fmt::Debug for Image<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Image<{C}>({}x{})", self.width, self.height)
    }
}

impl<const C: usize> Image<C> {
    /// An image filled with one value per channel.
    pub fn filled(width: u32, height: u32, value: [u8; C]) -> Self {
        // `repeat` copies in doubling blocks: a memset-like fill, not one push per pixel.
        let data = value.repeat(width as usize * height as usize);
        Self { width, height, data }
    }

    /// Wraps raw interleaved data; fails when the length does not match.
    pub fn from_raw(width: u32, height: u32, data: Vec<u8>) -> Result<Self, GeometryError> {
        if data.len() != width as usize * height as usize * C {
            let found_height = (data.len() / C.max(1)).checked_div(width as usize).unwrap_or(0);
            return Err(GeometryError::SizeMismatch {
                expected_width: width,
                expected_height: height,
                found_width: width,
                found_height: found_height as u32,
            });
        }
        Ok(Self { width, height, data })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Raw interleaved bytes.
    pub fn as_raw(&self) -> &[u8] {
        &self.data
    }

    /// Mutable raw interleaved bytes.
    pub fn as_raw_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// Consumes the image, returning its bytes.
    pub fn into_raw(self) -> Vec<u8> {
        self.data
    }

    /// The pixel at `(x, y)`.
    #[inline]
    pub fn pixel(&self, x: u32, y: u32) -> [u8; C] {
        let i = (y as usize * self.width as usize + x as usize) * C;
        let mut out = [0u8; C];
        out.copy_from_slice(&self.data[i..i + C]);
        out
    }

    /// Sets the pixel at `(x, y)`.
    #[inline]
    pub fn set_pixel(&mut self, x: u32, y: u32, value: [u8; C]) {
        let i = (y as usize * self.width as usize + x as usize) * C;
        self.data[i..i + C].copy_from_slice(&value);
    }

    /// Fails unless the image is `width × height`.
    pub fn expect_size(&self, width: u32, height: u32) -> Result<(), GeometryError> {
        if self.width != width || self.height != height {
            return Err(GeometryError::SizeMismatch {
                expected_width: width,
                expected_height: height,
                found_width: self.width,
                found_height: self.height,
            });
        }
        Ok(())
    }
}

/// Per-axis resampling taps: for each destination index, the source indices and weights.
struct AxisTaps {
    starts: Vec<usize>,
    weights: Vec<Vec<f32>>,
}

fn axis_taps(src: usize, dst: usize) -> AxisTaps {
    let scale = src as f64 / dst as f64;
    let mut starts = Vec::with_capacity(dst);
    let mut weights = Vec::with_capacity(dst);
    for i in 0..dst {
        if scale >= 1.0 {
            // Area filter: the destination pixel covers [i·s, (i+1)·s) of the source.
            let lo = i as f64 * scale;
            let hi = (i + 1) as f64 * scale;
            let first = lo.floor() as usize;
            let last = ((hi.ceil() as usize).min(src)).max(first + 1);
            let w: Vec<f32> = (first..last)
                .map(|j| ((hi.min(j as f64 + 1.0) - lo.max(j as f64)).max(0.0) / scale) as f32)
                .collect();
            starts.push(first);
            weights.push(w);
        } else {
            // Upscaling: an area filter degenerates to bilinear with half-pixel centres.
            let pos = ((i as f64 + 0.5) * scale - 0.5).max(0.0);
            let first = (pos.floor() as usize).min(src - 1);
            let frac = (pos - first as f64) as f32;
            if first + 1 < src {
                starts.push(first);
                weights.push(vec![1.0 - frac, frac]);
            } else {
                starts.push(first);
                weights.push(vec![1.0]);
            }
        }
    }
    AxisTaps { starts, weights }
}

/// Resizes with an area (box) filter when shrinking and bilinear when enlarging, per axis,
/// like OpenCV's `INTER_AREA`.
pub fn resize_area<const C: usize>(src: &Image<C>, width: u32, height: u32) -> Image<C> {
    if src.width == width && src.height == height {
        return src.clone();
    }
    let (sw, sh) = (src.width as usize, src.height as usize);
    let (dw, dh) = (width as usize, height as usize);
    let htaps = axis_taps(sw, dw);
    let vtaps = axis_taps(sh, dh);
    // Horizontal pass into f32 rows.
    let mut tmp = vec![0f32; dw * sh * C];
    for y in 0..sh {
        let row = &src.data[y * sw * C..(y + 1) * sw * C];
        let out = &mut tmp[y * dw * C..(y + 1) * dw * C];
        for x in 0..dw {
            let start = htaps.starts[x];
            let mut acc = [0f32; C];
            for (k, &w) in htaps.weights[x].iter().enumerate() {
                let p = &row[(start + k) * C..(start + k + 1) * C];
                for c in 0..C {
                    acc[c] += w * p[c] as f32;
                }
            }
            out[x * C..(x + 1) * C].copy_from_slice(&acc);
        }
    }
    // Vertical pass.
    let mut data = vec![0u8; dw * dh * C];
    for y in 0..dh {
        let start = vtaps.starts[y];
        let out = &mut data[y * dw * C..(y + 1) * dw * C];
        let mut acc = vec![0f32; dw * C];
        for (k, &w) in vtaps.weights[y].iter().enumerate() {
            let row = &tmp[(start + k) * dw * C..(start + k + 1) * dw * C];
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += w * v;
            }
        }
        for (o, a) in out.iter_mut().zip(acc) {
            *o = a.round().clamp(0.0, 255.0) as u8;
        }
    }
    Image { width, height, data }
}

/// Nearest-neighbour resampling of a row-major `sw × sh` map (labels, ids) to `w × h`, on
/// pixel centres as everywhere in this crate: destination pixel `x` takes source pixel
/// `floor((x + 0.5)·sw / w)`. Exact integer arithmetic, so the result never depends on
/// floating-point rounding.
///
/// # Panics
/// When `src.len() != sw·sh` or a source side is 0 while the destination is not empty.
pub fn resize_nearest<T: Copy>(src: &[T], sw: u32, sh: u32, w: u32, h: u32) -> Vec<T> {
    assert_eq!(src.len(), sw as usize * sh as usize, "source is not {sw}x{sh}");
    let centre = |i: u32, s: u32, d: u32| -> usize {
        let j = ((2 * i as u64 + 1) * s as u64) / (2 * d as u64);
        j.min(s as u64 - 1) as usize
    };
    let cols: Vec<usize> = (0..w).map(|x| centre(x, sw, w)).collect();
    let mut out = Vec::with_capacity(w as usize * h as usize);
    for y in 0..h {
        let row = centre(y, sh, h) * sw as usize;
        out.extend(cols.iter().map(|&sx| src[row + sx]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_uses_pixel_centres_and_is_exact_on_integer_ratios() {
        // 2x up: every source pixel becomes a 2x2 block.
        let up = resize_nearest(&[1u8, 2, 3, 4], 2, 2, 4, 4);
        assert_eq!(up, vec![1, 1, 2, 2, 1, 1, 2, 2, 3, 3, 4, 4, 3, 3, 4, 4]);
        // 3 -> 2: destination centres 0.75 and 2.25 of the source: pixels 0 and 2 (a floor
        // convention would take 0 and 1).
        assert_eq!(resize_nearest(&[10u16, 20, 30], 3, 1, 2, 1), vec![10, 30]);
        // Down and back up by an integer factor is the identity.
        let src: Vec<u8> = (0..12).collect();
        let big = resize_nearest(&src, 4, 3, 12, 9);
        assert_eq!(resize_nearest(&big, 12, 9, 4, 3), src);
    }

    #[test]
    fn halving_averages_two_by_two_blocks() {
        let src = Gray8::from_raw(4, 2, vec![0, 100, 200, 50, 100, 0, 50, 200]).unwrap();
        let out = resize_area(&src, 2, 1);
        assert_eq!(out.as_raw(), &[50, 125]);
    }

    #[test]
    fn fractional_shrink_preserves_mean_and_constant_images() {
        let src = Rgb8::filled(1600, 800, [10, 128, 250]);
        let out = resize_area(&src, 1024, 512);
        assert!(out.as_raw().chunks(3).all(|p| p == [10, 128, 250]));
        let data: Vec<u8> = (0..30 * 15).map(|i| (i * 7 % 256) as u8).collect();
        let src = Gray8::from_raw(30, 15, data.clone()).unwrap();
        let out = resize_area(&src, 20, 10);
        let mean_in: f64 = data.iter().map(|&v| v as f64).sum::<f64>() / data.len() as f64;
        let mean_out: f64 = out.as_raw().iter().map(|&v| v as f64).sum::<f64>() / 200.0;
        assert!((mean_in - mean_out).abs() < 1.0, "{mean_in} vs {mean_out}");
    }

    #[test]
    fn enlarging_interpolates() {
        let src = Gray8::from_raw(2, 1, vec![0, 200]).unwrap();
        let out = resize_area(&src, 4, 2);
        assert_eq!(out.as_raw()[..4], [0, 50, 150, 200]);
    }

    #[test]
    fn wrong_raw_length_is_refused() {
        assert!(Rgb8::from_raw(2, 2, vec![0; 11]).is_err());
    }
}
