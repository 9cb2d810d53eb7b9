//! Binary masks on the ERP: bitsets with bounding-box-limited set operations, and COCO RLE.

pub mod rle;

/// A binary mask, row-major bits (`ceil(w/64)` words per row).
#[derive(Clone, PartialEq, Eq)]
pub struct BitMask {
    width: u32,
    height: u32,
    stride: usize,
    words: Vec<u64>,
}

/// Where a [`BitMask`] has pixels: its rows and its 64-pixel words, both inclusive (the
/// words are not seam-aware: a mask across the seam spans every word).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Extent {
    /// First and last row with a pixel.
    pub rows: (u32, u32),
    /// First and last word (64 columns each) with a pixel in any row.
    pub words: (usize, usize),
}

impl Extent {
    /// The smallest extent holding both (of a union of two masks).
    pub fn union(a: Option<Extent>, b: Option<Extent>) -> Option<Extent> {
        match (a, b) {
            (Some(a), Some(b)) => Some(Extent {
                rows: (a.rows.0.min(b.rows.0), a.rows.1.max(b.rows.1)),
                words: (a.words.0.min(b.words.0), a.words.1.max(b.words.1)),
            }),
            (a, None) => a,
            (None, b) => b,
        }
    }
}

impl std::fmt::Debug for BitMask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "BitMask({}x{}, area {})", self.width, self.height, self.area())
    }
}

/// Inclusive pixel box `[x0, y0, x1, y1]`.
pub type PixelBox = [u32; 4];

impl BitMask {
    /// An empty mask.
    pub fn new(width: u32, height: u32) -> Self {
        let stride = (width as usize).div_ceil(64);
        Self { width, height, stride, words: vec![0; stride * height as usize] }
    }

    /// Width.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Sets pixel `(x, y)`.
    #[inline]
    pub fn set(&mut self, x: u32, y: u32) {
        let i = y as usize * self.stride + (x as usize >> 6);
        self.words[i] |= 1u64 << (x & 63);
    }

    /// Clears pixel `(x, y)`.
    #[inline]
    pub fn clear(&mut self, x: u32, y: u32) {
        let i = y as usize * self.stride + (x as usize >> 6);
        self.words[i] &= !(1u64 << (x & 63));
    }

    /// Whether pixel `(x, y)` is set.
    #[inline]
    pub fn get(&self, x: u32, y: u32) -> bool {
        let i = y as usize * self.stride + (x as usize >> 6);
        (self.words[i] >> (x & 63)) & 1 == 1
    }

    /// Sets pixels `x0..x1` of row `y`.
    pub fn set_run(&mut self, y: u32, x0: u32, x1: u32) {
        let x1 = x1.min(self.width);
        if x0 >= x1 {
            return;
        }
        let row = y as usize * self.stride;
        let (w0, w1) = ((x0 >> 6) as usize, ((x1 - 1) >> 6) as usize);
        // Bits x0 & 63 .. of the first word, up to bit (x1 − 1) & 63 of the last.
        let head = u64::MAX << (x0 & 63);
        let tail = u64::MAX >> (63 - ((x1 - 1) & 63));
        if w0 == w1 {
            self.words[row + w0] |= head & tail;
        } else {
            self.words[row + w0] |= head;
            for w in &mut self.words[row + w0 + 1..row + w1] {
                *w = u64::MAX;
            }
            self.words[row + w1] |= tail;
        }
    }

    /// Clears rows `y0..=y1`.
    pub fn clear_rows(&mut self, y0: u32, y1: u32) {
        let (a, b) = (y0 as usize * self.stride, (y1 as usize + 1).min(self.height as usize));
        if a < b * self.stride {
            self.words[a..b * self.stride].fill(0);
        }
    }

    /// The part of the mask inside the inclusive box `b`, as a mask of the box's size.
    pub fn crop(&self, b: PixelBox) -> BitMask {
        let (w, h) = (b[2] + 1 - b[0], b[3] + 1 - b[1]);
        let mut out = BitMask::new(w, h);
        let shift = b[0] & 63;
        for y in 0..h {
            let src = self.row(b[1] + y);
            let at = |i: usize| src.get(i).copied().unwrap_or(0);
            let first = (b[0] >> 6) as usize;
            for k in 0..out.stride {
                let lo = at(first + k) >> shift;
                let hi = if shift == 0 { 0 } else { at(first + k + 1) << (64 - shift) };
                out.words[y as usize * out.stride + k] = lo | hi;
            }
            // Nothing beyond the box's width.
            if w & 63 != 0 {
                out.words[y as usize * out.stride + out.stride - 1] &= u64::MAX >> (64 - (w & 63));
            }
        }
        out
    }

    /// Sets every pixel of `src` placed with its top-left corner at `(x0, y0)` (pixels
    /// falling outside are dropped).
    pub fn paste(&mut self, src: &BitMask, x0: u32, y0: u32) {
        let shift = x0 & 63;
        for y in 0..src.height.min(self.height.saturating_sub(y0)) {
            let row = (y0 + y) as usize * self.stride;
            for (k, &w) in src.row(y).iter().enumerate() {
                if w == 0 {
                    continue;
                }
                let dw = (x0 >> 6) as usize + k;
                if dw < self.stride {
                    self.words[row + dw] |= w << shift;
                }
                if shift != 0 && dw + 1 < self.stride {
                    self.words[row + dw + 1] |= w >> (64 - shift);
                }
            }
            // Nothing beyond the width.
            if self.width & 63 != 0 {
                self.words[row + self.stride - 1] &= u64::MAX >> (64 - (self.width & 63));
            }
        }
    }

    /// The mask of pixels of `labels` equal to `value`.
    pub fn from_labels(labels: &[u8], width: u32, height: u32, value: u8) -> Self {
        let mut m = Self::new(width, height);
        for (i, &l) in labels.iter().enumerate() {
            if l == value {
                m.set(i as u32 % width, i as u32 / width);
            }
        }
        m
    }

    /// Number of set pixels.
    pub fn area(&self) -> u64 {
        self.words.iter().map(|w| w.count_ones() as u64).sum()
    }

    /// Whether nothing is set.
    pub fn is_empty(&self) -> bool {
        self.words.iter().all(|&w| w == 0)
    }

    fn row(&self, y: u32) -> &[u64] {
        &self.words[y as usize * self.stride..(y as usize + 1) * self.stride]
    }

    /// Rows that hold at least one pixel, `[first, last]`.
    pub fn row_range(&self) -> Option<(u32, u32)> {
        let first = (0..self.height).find(|&y| self.row(y).iter().any(|&w| w != 0))?;
        let last = (0..self.height).rev().find(|&y| self.row(y).iter().any(|&w| w != 0))?;
        Some((first, last))
    }

    /// Bounding box (inclusive), `None` when empty. Columns are not seam-aware: a mask that
    /// wraps around the seam spans the full width.
    pub fn bbox(&self) -> Option<PixelBox> {
        let (y0, y1) = self.row_range()?;
        let mut x0 = u32::MAX;
        let mut x1 = 0;
        for y in y0..=y1 {
            for (wi, &w) in self.row(y).iter().enumerate() {
                if w != 0 {
                    x0 = x0.min(wi as u32 * 64 + w.trailing_zeros());
                    x1 = x1.max(wi as u32 * 64 + 63 - w.leading_zeros());
                }
            }
        }
        Some([x0, y0, x1, y1])
    }

    /// Pixels set in both, restricted to the rows both occupy.
    pub fn intersection(&self, other: &BitMask) -> u64 {
        let (Some((a0, a1)), Some((b0, b1))) = (self.row_range(), other.row_range()) else {
            return 0;
        };
        self.common_pixels(other, (a0.max(b0), a1.min(b1)), (0, self.stride.saturating_sub(1)))
    }

    /// Pixels set in both within rows `y0..=y1` and words `w0..=w1` (nothing when either
    /// range is empty).
    fn common_pixels(
        &self,
        other: &BitMask,
        (y0, y1): (u32, u32),
        (w0, w1): (usize, usize),
    ) -> u64 {
        if y0 > y1 || w0 > w1 {
            return 0;
        }
        let mut n = 0u64;
        for y in y0..=y1 {
            for (a, b) in self.row(y)[w0..=w1].iter().zip(&other.row(y)[w0..=w1]) {
                n += (a & b).count_ones() as u64;
            }
        }
        n
    }

    /// The rows and 64-pixel words the mask occupies, `None` when it is empty: computed once,
    /// it lets [`BitMask::intersection_within`] skip everything outside (one scan of the
    /// mask, like [`BitMask::row_range`]).
    pub fn extent(&self) -> Option<Extent> {
        let (y0, y1) = self.row_range()?;
        let (mut w0, mut w1) = (usize::MAX, 0);
        for y in y0..=y1 {
            for (i, &w) in self.row(y).iter().enumerate() {
                if w != 0 {
                    w0 = w0.min(i);
                    w1 = w1.max(i);
                }
            }
        }
        Some(Extent { rows: (y0, y1), words: (w0, w1) })
    }

    /// [`BitMask::intersection`] where `a` is this mask's [`Extent`] and `b` the other's (or
    /// extents that contain them): the same count, over the words both extents cover only.
    pub fn intersection_within(
        &self,
        a: Option<Extent>,
        other: &BitMask,
        b: Option<Extent>,
    ) -> u64 {
        let (Some(a), Some(b)) = (a, b) else { return 0 };
        let rows = (a.rows.0.max(b.rows.0), a.rows.1.min(b.rows.1));
        self.common_pixels(other, rows, (a.words.0.max(b.words.0), a.words.1.min(b.words.1)))
    }

    /// Intersection over union (0 when both are empty).
    pub fn iou(&self, other: &BitMask) -> f64 {
        let inter = self.intersection(other) as f64;
        let union = self.area() as f64 + other.area() as f64 - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }

    /// Sets every pixel of `other` too.
    pub fn union_with(&mut self, other: &BitMask) {
        for (a, b) in self.words.iter_mut().zip(&other.words) {
            *a |= b;
        }
    }

    /// Clears every pixel of `other`.
    pub fn subtract(&mut self, other: &BitMask) {
        for (a, b) in self.words.iter_mut().zip(&other.words) {
            *a &= !b;
        }
    }

    /// Whether any pixel of column `x` is set.
    pub fn column_any(&self, x: u32) -> bool {
        let Some((y0, y1)) = self.row_range() else { return false };
        (y0..=y1).any(|y| self.get(x, y))
    }

    /// For every column, whether any pixel in it is set (one OR over the rows).
    pub fn column_occupancy(&self) -> Vec<bool> {
        let mut acc = vec![0u64; self.stride];
        if let Some((y0, y1)) = self.row_range() {
            for y in y0..=y1 {
                for (a, w) in acc.iter_mut().zip(self.row(y)) {
                    *a |= w;
                }
            }
        }
        (0..self.width).map(|x| (acc[(x >> 6) as usize] >> (x & 63)) & 1 == 1).collect()
    }

    /// Rolls the mask horizontally by `shift` columns (pixel `x` moves to `(x + shift) mod w`).
    pub fn rolled(&self, shift: u32) -> BitMask {
        let mut out = BitMask::new(self.width, self.height);
        let Some((y0, y1)) = self.row_range() else { return out };
        for y in y0..=y1 {
            for x in 0..self.width {
                if self.get(x, y) {
                    out.set((x + shift) % self.width, y);
                }
            }
        }
        out
    }

    /// Row-major `u8` image: 1 where set.
    pub fn to_u8(&self) -> Vec<u8> {
        let mut out = vec![0u8; self.width as usize * self.height as usize];
        for y in 0..self.height {
            for x in 0..self.width {
                if self.get(x, y) {
                    out[(y * self.width + x) as usize] = 1;
                }
            }
        }
        out
    }

    /// Iterates set pixels as `(x, y)`, row by row.
    pub fn pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        let (y0, y1) = self.row_range().unwrap_or((1, 0));
        (y0..=y1).flat_map(move |y| {
            self.row(y).iter().enumerate().flat_map(move |(wi, &w)| {
                let mut bits = w;
                std::iter::from_fn(move || {
                    if bits == 0 {
                        return None;
                    }
                    let b = bits.trailing_zeros();
                    bits &= bits - 1;
                    Some((wi as u32 * 64 + b, y))
                })
            })
        })
    }
}

/// Connected components of the set pixels (8-connected, no wrap at the seam): a label per
/// pixel (0 = unset, 1.. = component) and each component's size.
pub fn components(mask: &BitMask) -> (Vec<u32>, Vec<u64>) {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let mut parent: Vec<u32> = vec![0];
    let mut labels = vec![0u32; w * h];
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for y in 0..h {
        for x in 0..w {
            if !mask.get(x as u32, y as u32) {
                continue;
            }
            let mut neighbours = [0u32; 4];
            let mut n = 0;
            if x > 0 && labels[y * w + x - 1] != 0 {
                neighbours[n] = labels[y * w + x - 1];
                n += 1;
            }
            if y > 0 {
                for dx in [-1i64, 0, 1] {
                    let nx = x as i64 + dx;
                    if nx >= 0 && (nx as usize) < w && labels[(y - 1) * w + nx as usize] != 0 {
                        neighbours[n] = labels[(y - 1) * w + nx as usize];
                        n += 1;
                    }
                }
            }
            let label = if n == 0 {
                let l = parent.len() as u32;
                parent.push(l);
                l
            } else {
                let mut root = find(&mut parent, neighbours[0]);
                for &nb in &neighbours[1..n] {
                    let r = find(&mut parent, nb);
                    if r != root {
                        let (lo, hi) = (root.min(r), root.max(r));
                        parent[hi as usize] = lo;
                        root = lo;
                    }
                }
                root
            };
            labels[y * w + x] = label;
        }
    }
    // Compact labels in raster order of first appearance.
    let mut remap = vec![0u32; parent.len()];
    let mut sizes: Vec<u64> = Vec::new();
    for l in labels.iter_mut() {
        if *l == 0 {
            continue;
        }
        let root = find(&mut parent, *l) as usize;
        if remap[root] == 0 {
            sizes.push(0);
            remap[root] = sizes.len() as u32;
        }
        *l = remap[root];
        sizes[*l as usize - 1] += 1;
    }
    (labels, sizes)
}

/// SAM's `remove_small_regions`: with `holes`, fills regions of unset pixels smaller than
/// `min_area`; without, removes components smaller than `min_area` (keeping the largest if
/// all are small). Returns the new mask and whether it changed.
pub fn fill_small(mask: &BitMask, min_area: u64, holes: bool) -> (BitMask, bool) {
    let (w, h) = (mask.width(), mask.height());
    let mut working = mask.clone();
    if holes {
        working = BitMask::new(w, h);
        for y in 0..h {
            for x in 0..w {
                if !mask.get(x, y) {
                    working.set(x, y);
                }
            }
        }
    }
    let (labels, sizes) = components(&working);
    let small: Vec<bool> = sizes.iter().map(|&s| s < min_area).collect();
    if !small.iter().any(|&s| s) {
        return (mask.clone(), false);
    }
    let mut out = BitMask::new(w, h);
    let keep_label = |l: u32| -> bool {
        if holes { l == 0 || small[l as usize - 1] } else { l != 0 && !small[l as usize - 1] }
    };
    let all_small = !holes && small.iter().all(|&s| s);
    let largest = sizes
        .iter()
        .enumerate()
        .max_by_key(|(i, s)| (**s, std::cmp::Reverse(*i)))
        .map(|(i, _)| i as u32 + 1);
    for (i, &l) in labels.iter().enumerate() {
        let keep = if all_small { Some(l) == largest } else { keep_label(l) };
        if keep {
            out.set(i as u32 % w, i as u32 / w);
        }
    }
    (out, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intersections_within_extents_count_what_the_full_scan_counts() {
        let (w, h) = (200, 40);
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        let mut masks = vec![BitMask::new(w, h)];
        for _ in 0..30 {
            let mut m = BitMask::new(w, h);
            let (x0, y0) = (next() % w, next() % h);
            let (x1, y1) = ((x0 + next() % 90).min(w - 1), (y0 + next() % 20).min(h - 1));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    if next() % 3 != 0 {
                        m.set(x, y);
                    }
                }
            }
            // One of them across the seam.
            if masks.len() == 5 {
                m.set(0, 3);
                m.set(w - 1, 3);
            }
            masks.push(m);
        }
        let ext: Vec<Option<Extent>> = masks.iter().map(BitMask::extent).collect();
        assert_eq!(ext[0], None);
        for (i, a) in masks.iter().enumerate() {
            for (j, b) in masks.iter().enumerate() {
                assert_eq!(a.intersection_within(ext[i], b, ext[j]), a.intersection(b), "{i} {j}");
            }
            let mut u = a.clone();
            u.union_with(&masks[(i + 1) % masks.len()]);
            assert_eq!(u.extent(), Extent::union(ext[i], ext[(i + 1) % masks.len()]), "{i}");
        }
    }

    #[test]
    fn area_bbox_iou_and_roll() {
        let mut a = BitMask::new(100, 10);
        for x in 10..20 {
            for y in 2..4 {
                a.set(x, y);
            }
        }
        assert_eq!(a.area(), 20);
        assert_eq!(a.bbox(), Some([10, 2, 19, 3]));
        let mut b = BitMask::new(100, 10);
        for x in 15..25 {
            for y in 2..4 {
                b.set(x, y);
            }
        }
        assert!((a.iou(&b) - 10.0 / 30.0).abs() < 1e-12);
        let r = a.rolled(95);
        assert!(r.get(5, 2) && r.get(14, 3) && !r.get(15, 3));
        assert!(!r.get(99, 2) && !r.get(4, 2));
        assert_eq!(r.area(), 20);
        assert_eq!(a.pixels().count(), 20);
        assert_eq!(BitMask::new(3, 3).bbox(), None);
    }

    fn from_rows(rows: &[&str]) -> BitMask {
        let mut m = BitMask::new(rows[0].len() as u32, rows.len() as u32);
        for (y, r) in rows.iter().enumerate() {
            for (x, c) in r.chars().enumerate() {
                if c == '#' {
                    m.set(x as u32, y as u32);
                }
            }
        }
        m
    }

    #[test]
    fn components_are_8_connected() {
        let m = from_rows(&["#..#", ".#..", "....", "##.#"]);
        let (labels, sizes) = components(&m);
        assert_eq!(sizes, vec![2, 1, 2, 1]);
        assert_eq!(labels[0], labels[5], "diagonal neighbours join");
    }

    #[test]
    fn small_holes_fill_and_small_islands_go() {
        let ring = from_rows(&["#####", "#...#", "#.#.#", "#...#", "#####", ".....", "....#"]);
        let (no_islands, changed) = fill_small(&ring, 3, false);
        assert!(changed && !no_islands.get(4, 6) && !no_islands.get(2, 2));
        let (filled, changed) = fill_small(&ring, 9, true);
        assert!(changed && filled.get(1, 1) && filled.get(3, 3));
        let (same, changed) = fill_small(&ring, 1, true);
        assert!(!changed && same == ring);
    }

    proptest::proptest! {
        #[test]
        fn runs_crops_and_pastes_agree_with_pixels(
            w in 1u32..200, h in 1u32..6,
            runs in proptest::collection::vec((0u32..6, 0u32..200, 0u32..90), 0..12),
        ) {
            let mut fast = BitMask::new(w, h);
            let mut slow = BitMask::new(w, h);
            for &(y, x0, len) in &runs {
                let y = y % h;
                fast.set_run(y, x0, x0 + len);
                for x in x0..(x0 + len).min(w) {
                    slow.set(x, y);
                }
            }
            proptest::prop_assert_eq!(&fast, &slow);
            if let Some(b) = slow.bbox() {
                let c = slow.crop(b);
                proptest::prop_assert_eq!(c.area(), slow.area());
                let mut back = BitMask::new(w, h);
                back.paste(&c, b[0], b[1]);
                proptest::prop_assert_eq!(&back, &slow);
                back.clear_rows(b[1], b[3]);
                proptest::prop_assert!(back.is_empty());
            }
        }
    }
}
