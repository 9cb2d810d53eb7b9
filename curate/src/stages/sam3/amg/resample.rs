//! Bilinear upsampling of the 288² logits to the crop as PyTorch does it
//! (`align_corners=False`, `f32` indices and weights), computed exactly but only where a
//! low-resolution quad straddles a threshold: stability counts, the mask box, the mask.

use super::*;

/// One axis of `F.interpolate(mode="bilinear", align_corners=False)` from `side` cells to
/// `out` pixels, with PyTorch's `f32` source index and weights.
#[derive(Debug, Clone)]
pub(super) struct Axis {
    /// Pixels whose first tap is cell `i`: `start[i]..start[i + 1]`.
    pub(super) start: Vec<u32>,
    /// Weight of the first tap, per pixel.
    pub(super) w0: Vec<f32>,
    /// Weight of the second tap (cell `min(i + 1, side − 1)`), per pixel.
    pub(super) w1: Vec<f32>,
    /// Pixels per cell: `start[i + 1] − start[i]`.
    pub(super) width: Vec<u32>,
}

impl Axis {
    pub(super) fn new(side: usize, out: u32) -> Self {
        let scale = side as f32 / out as f32;
        let mut start = vec![out; side + 1];
        let (mut w0, mut w1) = (Vec::with_capacity(out as usize), Vec::with_capacity(out as usize));
        for x in (0..out).rev() {
            let src = (scale * (x as f32 + 0.5) - 0.5).max(0.0);
            let i0 = (src.floor() as usize).min(side - 1);
            let l1 = (src - i0 as f32).clamp(0.0, 1.0);
            start[i0] = x;
            w0.push(1.0 - l1);
            w1.push(l1);
        }
        w0.reverse();
        w1.reverse();
        // Cells no pixel starts at (downsampling) own an empty range.
        for i in (0..side).rev() {
            start[i] = start[i].min(start[i + 1]);
        }
        let width = start.windows(2).map(|w| w[1] - w[0]).collect();
        Self { start, w0, w1, width }
    }

    pub(super) fn range(&self, i: usize) -> std::ops::Range<u32> {
        self.start[i]..self.start[i + 1]
    }
}

/// Bilinear upsampling of `side²` logits to a `w × h` crop, evaluated only where a
/// threshold is straddled.
#[derive(Debug, Clone)]
pub struct Resampler {
    pub(super) side: usize,
    #[cfg(test)]
    pub(super) width: u32,
    #[cfg(test)]
    pub(super) height: u32,
    pub(super) cols: Axis,
    pub(super) rows: Axis,
}

/// Cells `[c0, r0, c1, r1]` (inclusive) outside which every logit is at or below a threshold.
pub(super) type Region = [usize; 4];

impl Resampler {
    /// For `side × side` logits and a `width × height` crop.
    pub fn new(side: usize, width: u32, height: u32) -> Self {
        Self {
            side,
            #[cfg(test)]
            width,
            #[cfg(test)]
            height,
            cols: Axis::new(side, width),
            rows: Axis::new(side, height),
        }
    }

    #[cfg(test)]
    /// Every upsampled value, row-major (the reference the other methods agree with).
    pub fn upsample(&self, logits: &[f32]) -> Vec<f32> {
        let s = self.side;
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
        for j in 0..s {
            let j1 = (j + 1).min(s - 1);
            for y in self.rows.range(j) {
                let (wy0, wy1) = (self.rows.w0[y as usize], self.rows.w1[y as usize]);
                for i in 0..s {
                    let i1 = (i + 1).min(s - 1);
                    let q = [
                        logits[j * s + i],
                        logits[j * s + i1],
                        logits[j1 * s + i],
                        logits[j1 * s + i1],
                    ];
                    for x in self.cols.range(i) {
                        out.push(self.value(q, x, wy0, wy1));
                    }
                }
            }
        }
        out
    }

    #[inline]
    pub(super) fn value(&self, q: [f32; 4], x: u32, wy0: f32, wy1: f32) -> f32 {
        let (wx0, wx1) = (self.cols.w0[x as usize], self.cols.w1[x as usize]);
        (q[0] * wx0 + q[1] * wx1) * wy0 + (q[2] * wx0 + q[3] * wx1) * wy1
    }

    /// For the row pair `j`, `j + 1` and the quads `qx`: each quad's smallest and largest
    /// tap, into `qmin`/`qmax` (index 0 = the first quad of `qx`).
    pub(super) fn quad_bounds(
        &self,
        logits: &[f32],
        j: usize,
        qx: (usize, usize),
        b: &mut QuadBuf,
    ) {
        let s = self.side;
        let j1 = (j + 1).min(s - 1);
        let (q0, q1) = qx;
        let (ra, rb) = (&logits[j * s..(j + 1) * s], &logits[j1 * s..(j1 + 1) * s]);
        let n = q1 - q0 + 1;
        // Quads with a second tap to their right; the one at the last column (if any) has
        // both taps there.
        let pairs = n.min(s - 1 - q0);
        b.qmin.clear();
        b.qmax.clear();
        // Four shifted slices of equal length: the loops vectorise.
        let (a0, a1) = (&ra[q0..q0 + pairs], &ra[q0 + 1..q0 + pairs + 1]);
        let (c0, c1) = (&rb[q0..q0 + pairs], &rb[q0 + 1..q0 + pairs + 1]);
        let taps = a0.iter().zip(a1).zip(c0.iter().zip(c1));
        b.qmin.extend(taps.clone().map(|((&p, &q), (&r, &t))| min4(p, q, r, t)));
        b.qmax.extend(taps.map(|((&p, &q), (&r, &t))| max4(p, q, r, t)));
        if pairs < n {
            let (p, r) = (ra[s - 1], rb[s - 1]);
            b.qmin.push(min4(p, p, r, r));
            b.qmax.push(max4(p, p, r, r));
        }
    }

    /// The quad at cells `(i, j)` interpolated along x, for each of its pixel columns:
    /// `h0 = a·w0 + b·w1` (row `j`) and `h1` (row `j + 1`), so that a pixel is
    /// `h0·wy0 + h1·wy1`, the operations of [`Resampler::upsample`] in its order.
    pub(super) fn rows_of_quad(
        &self,
        logits: &[f32],
        j: usize,
        i: usize,
        h0: &mut Vec<f32>,
        h1: &mut Vec<f32>,
    ) {
        let s = self.side;
        let (i1, j1) = ((i + 1).min(s - 1), (j + 1).min(s - 1));
        let q = [logits[j * s + i], logits[j * s + i1], logits[j1 * s + i], logits[j1 * s + i1]];
        let xs = self.cols.range(i);
        let (w0, w1) = (
            &self.cols.w0[xs.start as usize..xs.end as usize],
            &self.cols.w1[xs.start as usize..xs.end as usize],
        );
        h0.extend(w0.iter().zip(w1).map(|(&u, &v)| q[0] * u + q[1] * v));
        h1.extend(w0.iter().zip(w1).map(|(&u, &v)| q[2] * u + q[3] * v));
    }

    /// The quads (by first cell) that can hold an upsampled value above the threshold of
    /// `region`: columns and rows, inclusive.
    pub(super) fn quads(&self, region: Region) -> ((usize, usize), (usize, usize)) {
        let [c0, r0, c1, r1] = region;
        ((c0.saturating_sub(1), c1), (r0.saturating_sub(1), r1))
    }

    #[cfg(test)]
    /// `(#(> hi), #(> lo))` over the upsampled crop, `lo ≤ hi`; `region` bounds the cells
    /// above `lo`.
    pub fn counts(&self, logits: &[f32], region: Region, hi: f32, lo: f32) -> (u64, u64) {
        self.counts_with(logits, region, hi, lo, &mut QuadBuf::default())
    }

    pub(super) fn counts_with(
        &self,
        logits: &[f32],
        region: Region,
        hi: f32,
        lo: f32,
        b: &mut QuadBuf,
    ) -> (u64, u64) {
        let (qx, qy) = self.quads(region);
        let widths = &self.cols.width[qx.0..=qx.1];
        let (mut n_hi, mut n_lo) = (0u64, 0u64);
        for j in qy.0..=qy.1 {
            let ys = self.rows.range(j);
            if ys.is_empty() {
                continue;
            }
            // Quads with all four taps above a threshold count whole; those straddling a
            // threshold are flagged. One pass over four shifted slices: it vectorises.
            let s = self.side;
            let j1 = (j + 1).min(s - 1);
            let (ra, rb) = (&logits[j * s..(j + 1) * s], &logits[j1 * s..(j1 + 1) * s]);
            let (q0, n) = (qx.0, qx.1 - qx.0 + 1);
            let pairs = n.min(s - 1 - q0);
            b.flags.clear();
            b.flags.resize(n, 0);
            let classify = |mn: f32, mx: f32, w: u32, f: &mut u8| {
                let mixed_lo = (mn <= lo) & (mx > lo);
                let mixed_hi = (mn <= hi) & (mx > hi);
                *f = u8::from(mixed_lo) | (u8::from(mixed_hi) << 1);
                (w * u32::from(mn > hi), w * u32::from(mn > lo))
            };
            let taps = ra[q0..q0 + pairs]
                .iter()
                .zip(&ra[q0 + 1..q0 + pairs + 1])
                .zip(rb[q0..q0 + pairs].iter().zip(&rb[q0 + 1..q0 + pairs + 1]));
            let (mut full_hi, mut full_lo) = (0u32, 0u32);
            for ((((&p, &q), (&r, &t)), &w), f) in taps.zip(widths).zip(b.flags.iter_mut()) {
                let (h, l) = classify(min4(p, q, r, t), max4(p, q, r, t), w, f);
                full_hi += h;
                full_lo += l;
            }
            if pairs < n {
                let (p, r) = (ra[s - 1], rb[s - 1]);
                let (h, l) = classify(
                    min4(p, p, r, r),
                    max4(p, p, r, r),
                    widths[n - 1],
                    &mut b.flags[n - 1],
                );
                full_hi += h;
                full_lo += l;
            }
            let rows = u64::from(ys.end - ys.start);
            n_hi += u64::from(full_hi) * rows;
            n_lo += u64::from(full_lo) * rows;
            // Quads straddling a threshold: every pixel interpolated.
            for (k, &f) in b.flags.iter().enumerate() {
                if f == 0 {
                    continue;
                }
                let (mixed_lo, mixed_hi) = (f & 1 != 0, f & 2 != 0);
                let i = qx.0 + k;
                b.h0.clear();
                b.h1.clear();
                self.rows_of_quad(logits, j, i, &mut b.h0, &mut b.h1);
                for y in ys.clone() {
                    let (wy0, wy1) = (self.rows.w0[y as usize], self.rows.w1[y as usize]);
                    for (&h0, &h1) in b.h0.iter().zip(&b.h1) {
                        let v = h0 * wy0 + h1 * wy1;
                        n_lo += u64::from(mixed_lo & (v > lo));
                        n_hi += u64::from(mixed_hi & (v > hi));
                    }
                }
            }
        }
        (n_hi, n_lo)
    }

    /// The inclusive box (crop frame) of the upsampled pixels `> t`, `None` when there are
    /// none; `region` bounds the cells above `t`. The box of [`Resampler::binarise`],
    /// without writing the mask: each edge is searched from the outside in, one line of
    /// quads at a time, so only the quads along the box's border are looked at.
    pub fn mask_box(&self, logits: &[f32], region: Region, t: f32) -> Option<PixelBox> {
        let (qx, qy) = self.quads(region);
        let top = (qy.0..=qy.1).find_map(|j| self.extreme_in_quad_row(logits, j, qx, t, false))?;
        let bottom =
            (qy.0..=qy.1).rev().find_map(|j| self.extreme_in_quad_row(logits, j, qx, t, true))?;
        let left = (qx.0..=qx.1).find_map(|i| self.extreme_in_quad_col(logits, i, qy, t, false))?;
        let right =
            (qx.0..=qx.1).rev().find_map(|i| self.extreme_in_quad_col(logits, i, qy, t, true))?;
        Some([left, top, right, bottom])
    }

    /// The four taps of the quad whose first cell is `(i, j)`.
    #[inline]
    pub(super) fn taps(&self, logits: &[f32], i: usize, j: usize) -> [f32; 4] {
        let s = self.side;
        let (i1, j1) = ((i + 1).min(s - 1), (j + 1).min(s - 1));
        [logits[j * s + i], logits[j * s + i1], logits[j1 * s + i], logits[j1 * s + i1]]
    }

    /// In the quad row `j` (quads `qx`), the first (or, `last`, the last) pixel row holding
    /// a pixel `> t`, as [`Resampler::binarise`] decides pixels: a quad with every tap above
    /// `t` is above everywhere, a straddling one is interpolated.
    pub(super) fn extreme_in_quad_row(
        &self,
        logits: &[f32],
        j: usize,
        qx: (usize, usize),
        t: f32,
        last: bool,
    ) -> Option<u32> {
        let ys = self.rows.range(j);
        if ys.is_empty() {
            return None;
        }
        let mut mixed: Vec<([f32; 4], std::ops::Range<u32>)> = Vec::new();
        for i in qx.0..=qx.1 {
            let xs = self.cols.range(i);
            if xs.is_empty() {
                continue;
            }
            let q = self.taps(logits, i, j);
            let (mn, mx) = (min4(q[0], q[1], q[2], q[3]), max4(q[0], q[1], q[2], q[3]));
            if mn > t {
                return Some(if last { ys.end - 1 } else { ys.start });
            }
            if mx > t {
                mixed.push((q, xs));
            }
        }
        let found = |y: u32| {
            let (wy0, wy1) = (self.rows.w0[y as usize], self.rows.w1[y as usize]);
            mixed.iter().any(|(q, xs)| xs.clone().any(|x| self.value(*q, x, wy0, wy1) > t))
        };
        if last { ys.rev().find(|&y| found(y)) } else { ys.clone().find(|&y| found(y)) }
    }

    /// In the quad column `i` (quads `qy`), the first (or, `last`, the last) pixel column
    /// holding a pixel `> t`; see [`Resampler::extreme_in_quad_row`].
    pub(super) fn extreme_in_quad_col(
        &self,
        logits: &[f32],
        i: usize,
        qy: (usize, usize),
        t: f32,
        last: bool,
    ) -> Option<u32> {
        let xs = self.cols.range(i);
        if xs.is_empty() {
            return None;
        }
        let mut mixed: Vec<([f32; 4], std::ops::Range<u32>)> = Vec::new();
        for j in qy.0..=qy.1 {
            let ys = self.rows.range(j);
            if ys.is_empty() {
                continue;
            }
            let q = self.taps(logits, i, j);
            let (mn, mx) = (min4(q[0], q[1], q[2], q[3]), max4(q[0], q[1], q[2], q[3]));
            if mn > t {
                return Some(if last { xs.end - 1 } else { xs.start });
            }
            if mx > t {
                mixed.push((q, ys));
            }
        }
        let found = |x: u32| {
            mixed.iter().any(|(q, ys)| {
                ys.clone().any(|y| {
                    let (wy0, wy1) = (self.rows.w0[y as usize], self.rows.w1[y as usize]);
                    self.value(*q, x, wy0, wy1) > t
                })
            })
        };
        if last { xs.rev().find(|&x| found(x)) } else { xs.clone().find(|&x| found(x)) }
    }

    #[cfg(test)]
    /// The upsampled mask `> t` (crop frame) and its inclusive box, `None` when empty;
    /// `region` bounds the cells above `t`. `scratch` is a crop-sized mask left empty.
    pub fn binarise(
        &self,
        logits: &[f32],
        region: Region,
        t: f32,
        scratch: &mut BitMask,
    ) -> Option<(PixelBox, BitMask)> {
        self.binarise_with(logits, region, t, scratch, &mut QuadBuf::default())
    }

    pub(super) fn binarise_with(
        &self,
        logits: &[f32],
        region: Region,
        t: f32,
        scratch: &mut BitMask,
        b: &mut QuadBuf,
    ) -> Option<(PixelBox, BitMask)> {
        let (qx, qy) = self.quads(region);
        let mut bx = [u32::MAX, u32::MAX, 0, 0];
        for j in qy.0..=qy.1 {
            let ys = self.rows.range(j);
            if ys.is_empty() {
                continue;
            }
            self.quad_bounds(logits, j, qx, b);
            // Spans of consecutive full quads (pixels), and the quads straddling t.
            b.spans.clear();
            b.mixed.clear();
            b.h0.clear();
            b.h1.clear();
            for (k, (&mn, &mx)) in b.qmin.iter().zip(&b.qmax).enumerate() {
                let xs = self.cols.range(qx.0 + k);
                if mn > t {
                    match b.spans.last_mut() {
                        Some(last) if last.1 == xs.start => last.1 = xs.end,
                        _ => b.spans.push((xs.start, xs.end)),
                    }
                } else if mx > t {
                    b.mixed.push((qx.0 + k, b.h0.len()));
                    self.rows_of_quad(logits, j, qx.0 + k, &mut b.h0, &mut b.h1);
                }
            }
            if b.spans.is_empty() && b.mixed.is_empty() {
                continue;
            }
            for y in ys {
                let (wy0, wy1) = (self.rows.w0[y as usize], self.rows.w1[y as usize]);
                let (mut x0, mut x1) = (u32::MAX, 0u32);
                for &(a, e) in &b.spans {
                    if a < e {
                        scratch.set_run(y, a, e);
                        (x0, x1) = (x0.min(a), x1.max(e - 1));
                    }
                }
                for &(i, at) in &b.mixed {
                    let xs = self.cols.range(i);
                    let (h0, h1) = (&b.h0[at..], &b.h1[at..]);
                    for ((x, &h0), &h1) in xs.zip(h0).zip(h1) {
                        if h0 * wy0 + h1 * wy1 > t {
                            scratch.set(x, y);
                            (x0, x1) = (x0.min(x), x1.max(x));
                        }
                    }
                }
                if x0 != u32::MAX {
                    bx = [bx[0].min(x0), bx[1].min(y), bx[2].max(x1), bx[3].max(y)];
                }
            }
        }
        if bx[0] == u32::MAX {
            return None;
        }
        let mask = scratch.crop(bx);
        scratch.clear_rows(bx[1], bx[3]);
        Some((bx, mask))
    }
}

#[inline]
pub(super) fn min4(a: f32, b: f32, c: f32, d: f32) -> f32 {
    let m = |x: f32, y: f32| if x < y { x } else { y };
    m(m(a, b), m(c, d))
}

#[inline]
pub(super) fn max4(a: f32, b: f32, c: f32, d: f32) -> f32 {
    let m = |x: f32, y: f32| if x > y { x } else { y };
    m(m(a, b), m(c, d))
}

/// Reusable buffers of the quad passes.
#[derive(Debug, Default)]
pub(super) struct QuadBuf {
    pub(super) qmin: Vec<f32>,
    pub(super) qmax: Vec<f32>,
    pub(super) flags: Vec<u8>,
    /// One quad's interpolation along x of its top and bottom taps, per pixel column.
    pub(super) h0: Vec<f32>,
    pub(super) h1: Vec<f32>,
    pub(super) spans: Vec<(u32, u32)>,
    /// Quads straddling the threshold, with where their columns start in `h0`, `h1`.
    pub(super) mixed: Vec<(usize, usize)>,
}

#[cfg(test)]
/// The cells above `t`, as an inclusive box, `None` when there are none.
pub fn region_above(logits: &[f32], side: usize, t: f32) -> Option<Region> {
    let mut scan = Scan::default();
    scan.run(logits, side, t, t);
    scan.above_lo
}
