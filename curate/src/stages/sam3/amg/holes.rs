//! SAM3's hole filling on the low-resolution logits (`fill_holes_in_mask_scores`): small
//! 8-connected components on either side of the threshold, labelled as runs per row.

use super::*;

#[cfg(test)]
/// SAM3's low-resolution post-processing (`SAM2Transforms.postprocess_masks` before its
/// upsampling) of one mask's `side × side` logits: every 8-connected component of cells
/// `≤ threshold` with at most `max_hole_area` cells (border-touching ones too) becomes
/// `threshold + 10`; then every 8-connected component of cells `> threshold` in the
/// original logits with at most `max_sprinkle_area` cells becomes `threshold − 10`. Returns
/// `None` when nothing changes, else the new logits, written into `out`.
pub fn fill_holes<'a>(
    logits: &[f32],
    side: usize,
    threshold: f32,
    max_hole_area: u32,
    max_sprinkle_area: u32,
    out: &'a mut Vec<f32>,
) -> Option<&'a [f32]> {
    let mut scan = Scan::default();
    scan.run(logits, side, threshold, threshold);
    let mut runs = RunLabels::default();
    let (h, s) = (max_hole_area, max_sprinkle_area);
    fill_small_cells(logits, side, threshold, scan.above_hi, h, s, &mut runs, out)
        .0
        .then_some(out.as_slice())
}

/// [`fill_holes`] with the box of cells above the threshold known (`fg`): whether `out`
/// holds changed logits, and the box of the cells filled as holes.
#[allow(clippy::too_many_arguments)]
pub(super) fn fill_small_cells(
    logits: &[f32],
    side: usize,
    t: f32,
    fg: Option<Region>,
    max_hole_area: u32,
    max_sprinkle_area: u32,
    runs: &mut RunLabels,
    out: &mut Vec<f32>,
) -> (bool, Option<Region>) {
    let mut changed = false;
    let mut filled: Option<Region> = None;
    let mut write = |out: &mut Vec<f32>, row: usize, x0: usize, x1: usize, value: f32| {
        if !changed {
            out.clear();
            out.extend_from_slice(logits);
            changed = true;
        }
        out[row * side + x0..row * side + x1].fill(value);
        if value > t {
            let b = filled.get_or_insert([x0, row, x1 - 1, row]);
            *b = [b[0].min(x0), b[1].min(row), b[2].max(x1 - 1), b[3].max(row)];
        }
    };
    let all = [0, 0, side - 1, side - 1];
    if max_hole_area > 0 {
        let area = u64::from(max_hole_area);
        match fg {
            // All background: one component of side² cells.
            None if (side * side) as u64 <= area => {
                for row in 0..side {
                    write(out, row, 0, side, t + 10.0);
                }
            }
            None => {}
            Some(f) => {
                // Every cell outside the box of foreground cells is background, and each
                // connected piece of that outside belongs to one component. When every
                // piece is larger than a hole, components reaching it are not holes and
                // only the box (plus a ring of one cell, for connectivity) needs labelling.
                let pieces = outside_pieces(f, side);
                let window = if pieces.iter().all(|&p| p == 0 || p > area) {
                    [
                        f[0].saturating_sub(1),
                        f[1].saturating_sub(1),
                        (f[2] + 1).min(side - 1),
                        (f[3] + 1).min(side - 1),
                    ]
                } else {
                    all
                };
                runs.label(logits, side, t, true, window, if window == all { all } else { f });
                for r in 0..runs.runs.len() {
                    let root = runs.find(r as u32) as usize;
                    if !runs.outside[root] && runs.area[root] <= area {
                        let (row, x0, x1) = runs.runs[r];
                        write(out, row as usize, x0 as usize, x1 as usize, t + 10.0);
                    }
                }
            }
        }
    }
    if max_sprinkle_area > 0
        && let Some(f) = fg
    {
        // Foreground components lie inside its box; labelled on the original logits.
        runs.label(logits, side, t, false, f, f);
        for r in 0..runs.runs.len() {
            let root = runs.find(r as u32) as usize;
            if runs.area[root] <= u64::from(max_sprinkle_area) {
                let (row, x0, x1) = runs.runs[r];
                write(out, row as usize, x0 as usize, x1 as usize, t - 10.0);
            }
        }
    }
    (changed, filled)
}

/// Areas of the connected pieces of the cells outside the box `f` (8-connected): the top
/// and bottom strips are apart when the box spans the full width, the left and right ones
/// when it spans the full height; otherwise all is one ring. Zero = no piece.
pub(super) fn outside_pieces(f: Region, side: usize) -> [u64; 2] {
    let s = side as u64;
    let [c0, r0, c1, r1] = f.map(|v| v as u64);
    let (left, right, top, bottom) = (c0, s - 1 - c1, r0, s - 1 - r1);
    if left == 0 && right == 0 {
        [top * s, bottom * s]
    } else if top == 0 && bottom == 0 {
        [left * s, right * s]
    } else {
        [s * s - (c1 - c0 + 1) * (r1 - r0 + 1), 0]
    }
}

/// 8-connected components of the cells on one side of a threshold, as runs per row.
#[derive(Default)]
pub(super) struct RunLabels {
    /// `(row, x0, x1)`, `x0..x1`, row-major.
    pub(super) runs: Vec<(u32, u32, u32)>,
    pub(super) parent: Vec<u32>,
    /// Cells per component, at the root run.
    pub(super) area: Vec<u64>,
    /// Whether the component reaches a cell outside the inner box, at the root run.
    pub(super) outside: Vec<bool>,
}

impl RunLabels {
    pub(super) fn find(&mut self, mut r: u32) -> u32 {
        while self.parent[r as usize] != r {
            let p = self.parent[self.parent[r as usize] as usize];
            self.parent[r as usize] = p;
            r = p;
        }
        r
    }

    /// Labels the cells `≤ t` (`background`) or `> t` of `logits` inside `window`
    /// (inclusive `[c0, r0, c1, r1]`), marking components that reach a cell outside
    /// `inner` (inside the window).
    pub(super) fn label(
        &mut self,
        logits: &[f32],
        side: usize,
        t: f32,
        background: bool,
        window: Region,
        inner: Region,
    ) {
        self.runs.clear();
        self.parent.clear();
        self.area.clear();
        self.outside.clear();
        let [wc0, wr0, wc1, wr1] = window;
        let mut prev = 0..0;
        for y in wr0..=wr1 {
            let row = &logits[y * side + wc0..=y * side + wc1];
            let start = self.runs.len();
            // A plain count vectorises; rows on one side only are one run or none.
            let above = row.iter().map(|&v| u32::from(v > t)).sum::<u32>() as usize;
            let inside = if background { row.len() - above } else { above };
            let off = wc0 as u32;
            if inside == row.len() {
                self.runs.push((y as u32, off, off + row.len() as u32));
            } else if inside > 0 {
                let mut x = 0;
                while x < row.len() {
                    while x < row.len() && ((row[x] > t) == background) {
                        x += 1;
                    }
                    let x0 = x;
                    while x < row.len() && ((row[x] > t) != background) {
                        x += 1;
                    }
                    if x > x0 {
                        self.runs.push((y as u32, off + x0 as u32, off + x as u32));
                    }
                }
            }
            let cur = start..self.runs.len();
            let ring_row = y < inner[1] || y > inner[3];
            for r in cur.clone() {
                self.parent.push(r as u32);
                let (_, a0, a1) = self.runs[r];
                self.area.push(u64::from(a1 - a0));
                self.outside
                    .push(ring_row || (a0 as usize) < inner[0] || (a1 as usize) > inner[2] + 1);
            }
            // Runs of adjacent rows touch (8-connected) when their column ranges, one
            // widened by a cell on each side, overlap.
            let (mut i, mut j) = (prev.start, cur.start);
            while i < prev.end && j < cur.end {
                let (_, p0, p1) = self.runs[i];
                let (_, c0, c1) = self.runs[j];
                if p0 <= c1 && c0 <= p1 {
                    let (a, b) = (self.find(i as u32), self.find(j as u32));
                    if a != b {
                        let (lo, hi) = (a.min(b), a.max(b));
                        self.parent[hi as usize] = lo;
                        self.area[lo as usize] += self.area[hi as usize];
                        self.outside[lo as usize] |= self.outside[hi as usize];
                    }
                }
                if p1 < c1 {
                    i += 1;
                } else {
                    j += 1;
                }
            }
            prev = cur;
        }
    }
}

/// One pass over a mask's logits: the boxes of the cells above two thresholds.
#[derive(Default)]
pub(super) struct Scan {
    pub(super) col_max: Vec<f32>,
    /// Cells `> hi`.
    pub(super) above_hi: Option<Region>,
    /// Cells `> lo`.
    pub(super) above_lo: Option<Region>,
}

impl Scan {
    pub(super) fn run(&mut self, logits: &[f32], side: usize, hi: f32, lo: f32) {
        self.col_max.clear();
        self.col_max.resize(side, f32::NEG_INFINITY);
        let (mut rows_hi, mut rows_lo) = (None::<(usize, usize)>, None::<(usize, usize)>);
        for (r, row) in logits.chunks_exact(side).enumerate() {
            // Counts and an element-wise maximum vectorise; the box comes from row counts
            // and column maxima.
            let (mut n_hi, mut n_lo) = (0u32, 0u32);
            for (m, &v) in self.col_max.iter_mut().zip(row) {
                n_hi += u32::from(v > hi);
                n_lo += u32::from(v > lo);
                *m = if v > *m { v } else { *m };
            }
            if n_hi > 0 {
                rows_hi = Some((rows_hi.map_or(r, |(a, _)| a), r));
            }
            if n_lo > 0 {
                rows_lo = Some((rows_lo.map_or(r, |(a, _)| a), r));
            }
        }
        let cols = |t: f32| {
            let first = self.col_max.iter().position(|&m| m > t)?;
            let last = self.col_max.iter().rposition(|&m| m > t)?;
            Some((first, last))
        };
        let boxed = |rows: Option<(usize, usize)>, cols: Option<(usize, usize)>| {
            let ((r0, r1), (c0, c1)) = (rows?, cols?);
            Some([c0, r0, c1, r1])
        };
        self.above_hi = boxed(rows_hi, cols(hi));
        self.above_lo = boxed(rows_lo, cols(lo));
    }
}
