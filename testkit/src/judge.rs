//! The test server's judge: which synthetic class the red contour encloses.

use curate::api::CLASSES;

/// What the judge saw.
#[derive(Debug, Clone, PartialEq)]
pub struct Judgement {
    /// The class the contour encloses, if any pixel beside it could be classified.
    pub class: Option<&'static str>,
    /// Red contour pixels found.
    pub contour_pixels: usize,
}

fn is_red(p: [u8; 3]) -> bool {
    p[0] > 170 && p[1] < 90 && p[2] < 90
}

fn chroma(p: [u8; 3]) -> Option<[f64; 3]> {
    let s = p[0] as f64 + p[1] as f64 + p[2] as f64;
    (s > 40.0).then(|| [p[0] as f64 / s, p[1] as f64 / s, p[2] as f64 / s])
}

fn classify(p: [u8; 3]) -> Option<usize> {
    let c = chroma(p)?;
    let mut best = (f64::INFINITY, 0);
    for (i, k) in CLASSES.iter().enumerate() {
        let s = k.albedo[0] + k.albedo[1] + k.albedo[2];
        let d = (0..3).map(|j| (c[j] - k.albedo[j] / s).powi(2)).sum::<f64>().sqrt();
        if d < best.0 {
            best = (d, i);
        }
    }
    (best.0 < 0.06).then_some(best.1)
}

/// Judges an RGB image (row-major, 3 bytes per pixel).
pub fn judge(rgb: &[u8], w: usize, h: usize) -> Judgement {
    let px = |x: usize, y: usize| -> [u8; 3] {
        let i = (y * w + x) * 3;
        [rgb[i], rgb[i + 1], rgb[i + 2]]
    };
    let red: Vec<bool> = (0..w * h).map(|i| is_red(px(i % w, i / w))).collect();
    let class_of: Vec<Option<usize>> =
        (0..w * h).map(|i| if red[i] { None } else { classify(px(i % w, i / w)) }).collect();
    // Outside: non-red pixels reachable from the border.
    let mut outside = vec![false; w * h];
    let mut stack: Vec<usize> = (0..w * h)
        .filter(|&i| (i % w == 0 || i % w == w - 1 || i / w == 0 || i / w == h - 1) && !red[i])
        .collect();
    for &i in &stack {
        outside[i] = true;
    }
    while let Some(i) = stack.pop() {
        let (x, y) = (i % w, i / w);
        for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
            if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                let j = ny as usize * w + nx as usize;
                if !red[j] && !outside[j] {
                    outside[j] = true;
                    stack.push(j);
                }
            }
        }
    }
    let n = CLASSES.len();
    let mut along = vec![0usize; n];
    let mut contour = 0;
    let r = 4i64;
    for y in 0..h {
        for x in 0..w {
            if !red[y * w + x] {
                continue;
            }
            contour += 1;
            let mut seen = vec![false; n];
            for dy in -r..=r {
                for dx in -r..=r {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx >= 0
                        && ny >= 0
                        && (nx as usize) < w
                        && (ny as usize) < h
                        && let Some(c) = class_of[ny as usize * w + nx as usize]
                    {
                        seen[c] = true;
                    }
                }
            }
            for c in 0..n {
                along[c] += usize::from(seen[c]);
            }
        }
    }
    let mut inside = vec![0usize; n];
    for i in 0..w * h {
        if !outside[i]
            && let Some(c) = class_of[i]
        {
            inside[c] += 1;
        }
    }
    let mut order: Vec<usize> = (0..n).filter(|&c| along[c] > 0).collect();
    order.sort_by(|&a, &b| along[b].cmp(&along[a]).then(a.cmp(&b)));
    let class = match order.as_slice() {
        [] => None,
        [only] => Some(*only),
        [a, b, ..] => {
            // Near-tie along the contour (an object on a wall): the enclosed one.
            if along[*b] as f64 >= 0.9 * along[*a] as f64 && inside[*b] > inside[*a] {
                Some(*b)
            } else {
                Some(*a)
            }
        }
    };
    Judgement { class: class.map(|c| CLASSES[c].name), contour_pixels: contour }
}
