//! The verifier's view of a mask: a local RGB crop around it (box plus margin, seam-aware),
//! resized to multiples of 32 with the long side at most `max_side`, and the mask's
//! contour drawn in pure red, 2 px thick, after resizing.

use crate::masks::BitMask;
use projection::{Rgb8, resize_area};

/// The column shift that makes a mask contiguous: a mask that wraps around the seam is
/// rolled so that its largest run of empty columns sits at the image border.
pub fn seam_shift(mask: &BitMask) -> u32 {
    let w = mask.width();
    let occupied = mask.column_occupancy();
    if !(occupied[0] && occupied[w as usize - 1]) || occupied.iter().all(|&o| o) {
        return 0;
    }
    // Longest circular run of empty columns.
    let (mut best_start, mut best_len, mut start, mut len) = (0u32, 0u32, 0u32, 0u32);
    for i in 0..2 * w {
        let x = i % w;
        if !occupied[x as usize] {
            if len == 0 {
                start = x;
            }
            len += 1;
            if len > best_len && len <= w {
                (best_start, best_len) = (start, len);
            }
        } else {
            len = 0;
        }
    }
    // Roll so that the middle of the gap becomes column 0.
    (w - (best_start + best_len / 2) % w) % w
}

fn roll(img: &Rgb8, shift: u32) -> Rgb8 {
    if shift == 0 {
        return img.clone();
    }
    let (w, h) = (img.width(), img.height());
    let mut out = Rgb8::filled(w, h, [0; 3]);
    for y in 0..h {
        for x in 0..w {
            out.set_pixel((x + shift) % w, y, img.pixel(x, y));
        }
    }
    out
}

/// Output size: long side clamped to `[256, max_side]`, both sides multiples of 32.
pub fn target_size(w: u32, h: u32, max_side: u32) -> (u32, u32) {
    let long = w.max(h) as f64;
    let target_long = long.clamp(256.0, max_side as f64);
    let scale = target_long / long;
    let round32 = |v: f64| (((v / 32.0).round() as u32).max(1)) * 32;
    (round32(w as f64 * scale).min(max_side), round32(h as f64 * scale).min(max_side))
}

/// Renders the crop for `mask` from the ERP `erp`.
pub fn render(erp: &Rgb8, mask: &BitMask, margin: f64, max_side: u32) -> Rgb8 {
    let shift = seam_shift(mask);
    let rolled;
    let (img, m) = if shift == 0 {
        (erp, std::borrow::Cow::Borrowed(mask))
    } else {
        rolled = roll(erp, shift);
        (&rolled, std::borrow::Cow::Owned(mask.rolled(shift)))
    };
    let (w, h) = (img.width(), img.height());
    let Some([x0, y0, x1, y1]) = m.bbox() else { return Rgb8::filled(32, 32, [0; 3]) };
    let (bw, bh) = ((x1 - x0 + 1) as f64, (y1 - y0 + 1) as f64);
    let mx = (bw * margin).max(16.0);
    let my = (bh * margin).max(16.0);
    let cx0 = (x0 as f64 - mx).max(0.0) as u32;
    let cy0 = (y0 as f64 - my).max(0.0) as u32;
    let cx1 = ((x1 as f64 + 1.0 + mx) as u32).min(w);
    let cy1 = ((y1 as f64 + 1.0 + my) as u32).min(h);
    let (cw, ch) = (cx1 - cx0, cy1 - cy0);
    let mut data = Vec::with_capacity((cw * ch * 3) as usize);
    let src = img.as_raw();
    for y in cy0..cy1 {
        let row = (y * w) as usize * 3;
        data.extend_from_slice(&src[row + cx0 as usize * 3..row + cx1 as usize * 3]);
    }
    let crop = Rgb8::from_raw(cw, ch, data).unwrap_or_else(|_| Rgb8::filled(cw, ch, [0; 3]));
    let (tw, th) = target_size(cw, ch, max_side);
    let mut out = resize_area(&crop, tw, th);
    // The mask at the output size (nearest, on pixel centres), with small holes filled so
    // the outline shows the region's shape rather than every speck inside it.
    let mut resized = BitMask::new(tw, th);
    for y in 0..th {
        for x in 0..tw {
            if sample(&m, cx0, cy0, cw, ch, tw, th, x, y) {
                resized.set(x, y);
            }
        }
    }
    let (resized, _) = crate::masks::fill_small(&resized, ((tw * th) as u64 / 200).max(16), true);
    // Contour: mask pixels within 2 px (Chebyshev) of a non-mask pixel, i.e. the mask minus
    // its erosion by a 5×5 square (separable: rows, then columns). Beyond the crop edge the
    // mask continues outward, so the edge is no contour.
    let (tw_u, th_u) = (tw as usize, th as usize);
    let on: Vec<u8> = (0..tw_u * th_u)
        .map(|i| u8::from(resized.get((i % tw_u) as u32, (i / tw_u) as u32)))
        .collect();
    let mut rows = vec![0u8; tw_u * th_u];
    for y in 0..th_u {
        for x in 0..tw_u {
            let lo = x.saturating_sub(2);
            let hi = (x + 2).min(tw_u - 1);
            rows[y * tw_u + x] = (lo..=hi).map(|k| on[y * tw_u + k]).min().unwrap_or(0);
        }
    }
    for y in 0..th_u {
        let lo = y.saturating_sub(2);
        let hi = (y + 2).min(th_u - 1);
        for x in 0..tw_u {
            let eroded = (lo..=hi).map(|k| rows[k * tw_u + x]).min().unwrap_or(0);
            if on[y * tw_u + x] == 1 && eroded == 0 {
                out.set_pixel(x as u32, y as u32, [255, 0, 0]);
            }
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn sample(
    m: &BitMask,
    cx0: u32,
    cy0: u32,
    cw: u32,
    ch: u32,
    tw: u32,
    th: u32,
    x: u32,
    y: u32,
) -> bool {
    let sx = (((x as f64 + 0.5) * cw as f64 / tw as f64) as u32).min(cw - 1);
    let sy = (((y as f64 + 0.5) * ch as f64 / th as f64) as u32).min(ch - 1);
    m.get(cx0 + sx, cy0 + sy)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_multiples_of_32_within_the_limits() {
        assert_eq!(target_size(1024, 300, 512), (512, 160));
        assert_eq!(
            target_size(40, 30, 512),
            (256, 192),
            "tiny crops are enlarged to a 256 px long side"
        );
        assert_eq!(target_size(300, 300, 512), (288, 288));
        let (w, h) = target_size(777, 123, 512);
        assert!(w % 32 == 0 && h % 32 == 0 && w.max(h) <= 512);
    }

    #[test]
    fn a_mask_across_the_seam_is_rolled_contiguous() {
        let mut m = BitMask::new(100, 10);
        for x in (95..100).chain(0..5) {
            m.set(x, 5);
        }
        let s = seam_shift(&m);
        let r = m.rolled(s);
        let b = r.bbox().unwrap();
        assert_eq!(b[2] - b[0] + 1, 10, "contiguous after the roll: {b:?}");
        let mut inner = BitMask::new(100, 10);
        inner.set(50, 5);
        assert_eq!(seam_shift(&inner), 0);
    }

    #[test]
    fn the_contour_is_pure_red_on_the_mask_boundary_only() {
        let mut erp = Rgb8::filled(200, 100, [10, 200, 10]);
        let mut m = BitMask::new(200, 100);
        for y in 40..60 {
            for x in 80..120 {
                m.set(x, y);
                erp.set_pixel(x, y, [10, 10, 200]);
            }
        }
        let out = render(&erp, &m, 0.25, 512);
        assert_eq!(out.width() % 32, 0);
        let red = out.as_raw().chunks(3).filter(|p| *p == [255, 0, 0]).count();
        assert!(red > 100, "{red} red pixels");
        // The centre of the mask and the far background are not red.
        assert_ne!(out.pixel(out.width() / 2, out.height() / 2), [255, 0, 0]);
        assert_ne!(out.pixel(2, 2), [255, 0, 0]);
    }
}
