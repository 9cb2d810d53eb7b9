//! What the audit draws: readable crops of masks of any shape, mask outlines as SVG paths,
//! the SVG filter that colours label maps in the browser, and the confusion matrix.

use std::fmt::Write as _;

use crate::masks::BitMask;
use crate::stages::verify::crop::seam_shift;
use projection::{Rgb8, resize_area};

/// A crop of `erp` around `mask` for a person to read: aspect-preserving, with context
/// around the mask (a margin of half its size, at least 24 px), widened so that neither
/// side is under a third of the other (a ceiling mask is not a strip), the long side at
/// most `max_side`, the outline drawn 3 px red with a 1 px white halo outside it. Seam-aware
/// (the panorama is rolled so the mask is contiguous).
pub fn readable_crop(erp: &Rgb8, mask: &BitMask, max_side: u32) -> Rgb8 {
    let (w, h) = (erp.width(), erp.height());
    let shift = seam_shift(mask);
    let rolled_mask;
    let m = if shift == 0 {
        mask
    } else {
        rolled_mask = mask.rolled(shift);
        &rolled_mask
    };
    let Some([x0, y0, x1, y1]) = m.bbox() else { return Rgb8::filled(64, 32, [0; 3]) };
    let (bw, bh) = ((x1 - x0 + 1) as f64, (y1 - y0 + 1) as f64);
    let (mut cw, mut ch) = (bw + (bw * 0.5).max(48.0), bh + (bh * 0.5).max(48.0));
    // No side under a third of the other: add context, never squash.
    cw = cw.max(ch / 3.0).min(w as f64);
    ch = ch.max(cw / 3.0).min(h as f64);
    let (cx, cy) = ((x0 + x1 + 1) as f64 / 2.0, (y0 + y1 + 1) as f64 / 2.0);
    let left = (cx - cw / 2.0).round() as i64;
    let top = (cy - ch / 2.0).round().clamp(0.0, (h as f64 - ch).max(0.0)) as i64;
    let (cw, ch) = (cw.round() as u32, ch.round() as u32);
    // Columns wrap around the seam (in the rolled frame), rows clamp.
    let src = |x: i64, y: i64| -> [u8; 3] {
        let xs = ((x - shift as i64).rem_euclid(w as i64)) as u32;
        erp.pixel(xs, y.clamp(0, h as i64 - 1) as u32)
    };
    let mut crop = Rgb8::filled(cw, ch, [0; 3]);
    let mut inside = BitMask::new(cw, ch);
    for y in 0..ch {
        for x in 0..cw {
            let (gx, gy) = (left + x as i64, top + y as i64);
            crop.set_pixel(x, y, src(gx, gy));
            let (mx, my) = (gx.rem_euclid(w as i64) as u32, gy.clamp(0, h as i64 - 1) as u32);
            if m.get(mx, my) {
                inside.set(x, y);
            }
        }
    }
    let scale = (max_side as f64 / cw.max(ch) as f64).min(2.0);
    let (tw, th) =
        (((cw as f64 * scale).round() as u32).max(1), ((ch as f64 * scale).round() as u32).max(1));
    let mut out = resize_area(&crop, tw, th);
    let at = |x: u32, y: u32| {
        let sx = (((x as f64 + 0.5) / scale) as u32).min(cw - 1);
        let sy = (((y as f64 + 0.5) / scale) as u32).min(ch - 1);
        inside.get(sx, sy)
    };
    let mut on = vec![false; (tw * th) as usize];
    for y in 0..th {
        for x in 0..tw {
            on[(y * tw + x) as usize] = at(x, y);
        }
    }
    // Distance (Chebyshev, capped at 4) to the other side of the boundary: inside pixels
    // within 3 px are the red outline, outside pixels within 1 px the white halo.
    let near = |x: u32, y: u32, r: i64, want: bool| -> bool {
        for dy in -r..=r {
            for dx in -r..=r {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if nx < 0 || ny < 0 || nx >= tw as i64 || ny >= th as i64 {
                    continue;
                }
                if on[(ny as u32 * tw + nx as u32) as usize] == want {
                    return true;
                }
            }
        }
        false
    };
    for y in 0..th {
        for x in 0..tw {
            let i = on[(y * tw + x) as usize];
            if i && near(x, y, 2, false) {
                out.set_pixel(x, y, [255, 0, 0]);
            } else if !i && near(x, y, 1, true) {
                out.set_pixel(x, y, [255, 255, 255]);
            }
        }
    }
    out
}

/// The outline of `mask` as an SVG path in its own pixel frame, traced on a grid of
/// `cell`×`cell` pixels (a cell is in when any of its pixels is): closed loops of
/// horizontal and vertical runs, relative commands, so a large mask stays a few kB.
pub fn outline_path(mask: &BitMask, cell: u32) -> String {
    let (w, h) = (mask.width().div_ceil(cell), mask.height().div_ceil(cell));
    let mut grid = vec![false; (w * h) as usize];
    for (x, y) in mask.pixels() {
        grid[((y / cell) * w + x / cell) as usize] = true;
    }
    let at = |x: i64, y: i64| -> bool {
        x >= 0 && y >= 0 && x < w as i64 && y < h as i64 && grid[(y as u32 * w + x as u32) as usize]
    };
    // Directed boundary edges with the inside on the left (x right, y down): from each
    // corner, the edges that start there.
    use std::collections::BTreeMap;
    let mut next: BTreeMap<(i64, i64), Vec<(i64, i64)>> = BTreeMap::new();
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            if !at(x, y) {
                continue;
            }
            if !at(x, y - 1) {
                next.entry((x + 1, y)).or_default().push((x, y));
            }
            if !at(x, y + 1) {
                next.entry((x, y + 1)).or_default().push((x + 1, y + 1));
            }
            if !at(x - 1, y) {
                next.entry((x, y)).or_default().push((x, y + 1));
            }
            if !at(x + 1, y) {
                next.entry((x + 1, y + 1)).or_default().push((x + 1, y));
            }
        }
    }
    let mut d = String::new();
    let c = cell as i64;
    while let Some((&start, _)) = next.iter().next() {
        let mut points = vec![start];
        let mut at_p = start;
        while let Some(list) = next.get_mut(&at_p) {
            let Some(to) = list.pop() else { break };
            if list.is_empty() {
                next.remove(&at_p);
            }
            points.push(to);
            at_p = to;
            if to == start {
                break;
            }
        }
        // Keep only the corners where the direction changes.
        let mut corners = vec![points[0]];
        for i in 1..points.len() - 1 {
            let (a, b, cpt) = (points[i - 1], points[i], points[i + 1]);
            if (b.0 - a.0, b.1 - a.1) != (cpt.0 - b.0, cpt.1 - b.1) {
                corners.push(b);
            }
        }
        let _ = write!(d, "M{} {}", corners[0].0 * c, corners[0].1 * c);
        for pair in corners.windows(2) {
            let (dx, dy) = ((pair[1].0 - pair[0].0) * c, (pair[1].1 - pair[0].1) * c);
            if dy == 0 {
                let _ = write!(d, "h{dx}");
            } else {
                let _ = write!(d, "v{dy}");
            }
        }
        d.push('z');
    }
    d
}

/// An SVG filter (put it once in a page) that turns a grey label map (value = class id,
/// 255 = none) into class colours, transparent where there is no label: CSS
/// `filter: url(#classes)` on the `<img>`. Computed in sRGB, so values map exactly.
pub fn class_filter(colors: &[[u8; 3]]) -> String {
    let table = |c: usize| -> String {
        (0..256)
            .map(|v| {
                let x = colors.get(v).map_or(0, |rgb| rgb[c]);
                format!("{:.4}", x as f64 / 255.0)
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    let alpha: String = (0..256)
        .map(|v| if v == 255 || v >= colors.len() { "0" } else { "1" })
        .collect::<Vec<_>>()
        .join(" ");
    format!(
        "<svg width=\"0\" height=\"0\" style=\"position:absolute\" aria-hidden=\"true\"><filter id=\"classes\" color-interpolation-filters=\"sRGB\"><feComponentTransfer><feFuncR type=\"discrete\" tableValues=\"{}\"/><feFuncG type=\"discrete\" tableValues=\"{}\"/><feFuncB type=\"discrete\" tableValues=\"{}\"/><feFuncA type=\"discrete\" tableValues=\"{alpha}\"/></feComponentTransfer></filter></svg>",
        table(0),
        table(1),
        table(2)
    )
}

/// Rows: ground-truth classes; columns: predicted classes and "none"; cells coloured by the
/// row-normalised share, the count in the tooltip. Only classes with ground-truth pixels or
/// predictions are drawn. `names` label both axes (`counts[g][p]`, `p == names.len()` none).
pub fn confusion_svg(names: &[String], counts: &[Vec<u64>]) -> String {
    let shown: Vec<usize> = (0..names.len())
        .filter(|&i| {
            counts[i].iter().any(|&c| c > 0)
                || counts.iter().any(|row| row.get(i).is_some_and(|&c| c > 0))
        })
        .collect();
    let names: Vec<String> = shown.iter().map(|&i| names[i].clone()).collect();
    let counts: Vec<Vec<u64>> = shown
        .iter()
        .map(|&g| {
            let mut row: Vec<u64> = shown.iter().map(|&p| counts[g][p]).collect();
            row.push(counts[g].last().copied().unwrap_or(0));
            row
        })
        .collect();
    let n = names.len();
    // Margins that fit the longest name (about 6.5 px a character at 11 px; the column
    // names are turned by 60°, so they rise by sin 60° of their length).
    let longest = names.iter().map(|n| n.chars().count()).max().unwrap_or(0).max(6) as f64;
    let cell = 22usize;
    let (left, top) = ((12.0 + 6.5 * longest) as usize, (16.0 + 6.5 * longest * 0.87) as usize);
    let (wpx, hpx) = (left + (n + 1) * cell + 10, top + n * cell + 10);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" id=\"confusion\" width=\"{wpx}\" height=\"{hpx}\" font-size=\"11\" font-family=\"sans-serif\">"
    );
    for (i, name) in names.iter().enumerate() {
        let name = super::escape(name);
        let y = top + i * cell + cell * 3 / 4;
        let _ = write!(s, "<text x=\"{}\" y=\"{y}\" text-anchor=\"end\">{name}</text>", left - 4);
        let x = left + i * cell + cell / 2;
        let _ =
            write!(s, "<text transform=\"translate({x},{}) rotate(-60)\">{name}</text>", top - 4);
    }
    let _ = write!(
        s,
        "<text transform=\"translate({},{}) rotate(-60)\">(none)</text>",
        left + n * cell + cell / 2,
        top - 4
    );
    for (g, row) in counts.iter().enumerate() {
        let total: u64 = row.iter().sum();
        for (p, &c) in row.iter().enumerate() {
            let share = if total > 0 { c as f64 / total as f64 } else { 0.0 };
            let shade = (255.0 * (1.0 - share)).round() as u8;
            let fill = if g == p {
                format!("rgb({shade},255,{shade})")
            } else {
                format!("rgb(255,{shade},{shade})")
            };
            let (x, y) = (left + p * cell, top + g * cell);
            let _ = write!(
                s,
                "<rect x=\"{x}\" y=\"{y}\" width=\"{cell}\" height=\"{cell}\" fill=\"{fill}\" stroke=\"#ddd\"><title>{} → {}: {c} px ({:.1}%)</title></rect>",
                super::escape(&names[g]),
                super::escape(names.get(p).map_or("(none)", String::as_str)),
                100.0 * share
            );
            // The share in percent where it is large enough to matter (the rest on hover).
            if share >= 0.1 {
                let _ = write!(
                    s,
                    "<text x=\"{}\" y=\"{}\" font-size=\"9\" text-anchor=\"middle\" pointer-events=\"none\">{:.0}</text>",
                    x + cell / 2,
                    y + cell * 2 / 3,
                    100.0 * share
                );
            }
        }
    }
    s.push_str("</svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(w: u32, h: u32, xs: std::ops::Range<u32>, ys: std::ops::Range<u32>) -> BitMask {
        let mut m = BitMask::new(w, h);
        for y in ys {
            for x in xs.clone() {
                m.set(x, y);
            }
        }
        m
    }

    #[test]
    fn a_rectangle_outlines_as_one_four_sided_loop() {
        let m = rect(100, 50, 10..30, 5..15);
        let d = outline_path(&m, 1);
        assert_eq!(d, "M10 5v10h20v-10z", "three sides and the closing one");
        // A hole gives a second loop.
        let mut ring = rect(100, 50, 10..40, 5..30);
        for y in 10..20 {
            for x in 20..30 {
                ring.clear(x, y);
            }
        }
        assert_eq!(outline_path(&ring, 1).matches('M').count(), 2);
    }

    #[test]
    fn crops_of_strips_keep_their_aspect_and_add_context() {
        let erp = Rgb8::filled(1024, 512, [40, 40, 40]);
        // A ceiling: the full width, 60 rows.
        let ceiling = rect(1024, 512, 0..1024, 0..60);
        let c = readable_crop(&erp, &ceiling, 384);
        assert!(c.width() <= 384 && c.height() * 3 >= c.width(), "{}x{}", c.width(), c.height());
        let red = c.as_raw().chunks(3).filter(|p| *p == [255, 0, 0]).count();
        assert!(red > 200, "the outline is drawn ({red} px)");
        // A small object keeps its shape: no stretching.
        let cup = rect(1024, 512, 500..520, 300..310);
        let c = readable_crop(&erp, &cup, 384);
        assert!(c.width() >= c.height());
    }

    #[test]
    fn the_class_filter_maps_each_value_and_hides_unlabelled_pixels() {
        let f = class_filter(&[[255, 0, 0], [0, 255, 0]]);
        let tables: Vec<&str> =
            f.split("tableValues=\"").skip(1).map(|t| t.split('"').next().unwrap()).collect();
        let r: Vec<&str> = tables[0].split(' ').collect();
        assert_eq!((r.len(), r[0], r[1]), (256, "1.0000", "0.0000"));
        let a: Vec<&str> = tables[3].split(' ').collect();
        assert_eq!((a[0], a[1], a[2], a[255]), ("1", "1", "0", "0"));
        assert!(f.contains("color-interpolation-filters=\"sRGB\""));
    }
}
