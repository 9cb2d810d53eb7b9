//! PanSt3R's default panoptic post-processing (`panoptic_inference_v2`), ported exactly:
//! sigmoid class scores and masks, bilinear upsampling (`align_corners=False`), queries
//! kept above a score, two rounds of "each pixel to the kept query with the highest
//! score·p (lowest index on ties), counted only where p ≥ 0.25; a query survives if its
//! counted area is at least half its p ≥ 0.5 area over all views". Instance identity is
//! then discarded: the result is one semantic label map per view.

/// Post-processing parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanopticParams {
    /// Keep queries whose best class probability is above this.
    pub score_thresh: f32,
    /// Count a pixel for its query only if p ≥ this.
    pub mask_threshold: f32,
    /// A query survives if counted area / area(p ≥ 0.5) ≥ this.
    pub overlap_threshold: f32,
    /// Rounds.
    pub iterations: u32,
}

/// Per-query facts of the result.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryInfo {
    /// Best class probability.
    pub score: f32,
    /// Its class.
    pub label: usize,
    /// Passed the score threshold.
    pub kept: bool,
    /// Survived every round.
    pub selected: bool,
    /// Pixels assigned in the last round it took part in.
    pub area: u64,
    /// Pixels with p ≥ 0.5 over all views.
    pub mask_area: u64,
}

/// The semantic result: one label map per view (`255` = void) and query facts.
#[derive(Debug, Clone, PartialEq)]
pub struct Panoptic {
    /// `V` maps of `H · W` labels.
    pub labels: Vec<Vec<u8>>,
    /// Per query.
    pub queries: Vec<QueryInfo>,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Bilinear source taps of `align_corners=False` resizing from `n_in` to `n_out`.
fn taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|d| {
            let s = ((d as f64 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (s.floor() as usize).min(n_in - 1);
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, (s - i0 as f64) as f32)
        })
        .collect()
}

/// Each query's best class and its probability, kept when above `score_thresh`.
fn best_classes(cls: &[f32], queries: usize, classes: usize, score_thresh: f32) -> Vec<QueryInfo> {
    (0..queries)
        .map(|q| {
            let row = &cls[q * classes..(q + 1) * classes];
            let mut best = (f32::NEG_INFINITY, 0);
            for (c, &l) in row.iter().enumerate() {
                let s = sigmoid(l);
                if s > best.0 {
                    best = (s, c);
                }
            }
            QueryInfo {
                score: best.0,
                label: best.1,
                kept: best.0 > score_thresh,
                selected: false,
                area: 0,
                mask_area: 0,
            }
        })
        .collect()
}

/// Runs the post-processing.
///
/// `cls` is `Q × C` class logits; `masks` is `V × Q × h × w` mask logits; the output maps
/// are `out_h × out_w`. `label_of(c)` maps a class index to the `u8` written (the
/// vocabulary id; ids ≥ 255 are impossible for a validated vocabulary).
#[allow(clippy::too_many_arguments)]
pub fn panoptic_v2(
    cls: &[f32],
    masks: &[f32],
    (views, queries, classes): (usize, usize, usize),
    (h, w): (usize, usize),
    (out_h, out_w): (usize, usize),
    p: &PanopticParams,
) -> Panoptic {
    let mut info = best_classes(cls, queries, classes, p.score_thresh);
    let mut active: Vec<usize> = (0..queries).filter(|&q| info[q].kept).collect();
    // Sigmoid of the low-resolution masks of the kept queries only.
    let lowres: Vec<Vec<f32>> = active
        .iter()
        .map(|&q| {
            let mut m = Vec::with_capacity(views * h * w);
            for v in 0..views {
                let base = (v * queries + q) * h * w;
                m.extend(masks[base..base + h * w].iter().map(|&l| sigmoid(l)));
            }
            m
        })
        .collect();
    let slot: Vec<Option<usize>> = {
        let mut s = vec![None; queries];
        for (k, &q) in active.iter().enumerate() {
            s[q] = Some(k);
        }
        s
    };
    let ys = taps(h, out_h);
    let xs = taps(w, out_w);
    let prob = |k: usize, v: usize, y: usize, x: usize| -> f32 {
        let m = &lowres[k][v * h * w..(v + 1) * h * w];
        let (y0, y1, fy) = ys[y];
        let (x0, x1, fx) = xs[x];
        let top = m[y0 * w + x0] * (1.0 - fx) + m[y0 * w + x1] * fx;
        let bottom = m[y1 * w + x0] * (1.0 - fx) + m[y1 * w + x1] * fx;
        top * (1.0 - fy) + bottom * fy
    };
    let mut labels = vec![vec![255u8; out_h * out_w]; views];
    let mut first_round = true;
    for _ in 0..p.iterations {
        if active.is_empty() {
            for l in labels.iter_mut() {
                l.fill(255);
            }
            break;
        }
        let mut area = vec![0u64; queries];
        let mut winner = vec![vec![u32::MAX; out_h * out_w]; views];
        for v in 0..views {
            for y in 0..out_h {
                for x in 0..out_w {
                    let mut best = (f32::NEG_INFINITY, usize::MAX, 0.0f32);
                    for &q in &active {
                        let Some(k) = slot[q] else { continue };
                        let pq = prob(k, v, y, x);
                        if first_round && pq >= 0.5 {
                            info[q].mask_area += 1;
                        }
                        // Strictly greater: the lowest query index wins ties, as torch.argmax.
                        let s = info[q].score * pq;
                        if s > best.0 {
                            best = (s, q, pq);
                        }
                    }
                    if best.1 != usize::MAX && best.2 >= p.mask_threshold {
                        area[best.1] += 1;
                        winner[v][y * out_w + x] = best.1 as u32;
                    }
                }
            }
        }
        first_round = false;
        let selected: Vec<usize> = active
            .iter()
            .copied()
            .filter(|&q| {
                let orig = info[q].mask_area;
                area[q] > 0
                    && orig > 0
                    && area[q] as f64 / orig as f64 >= p.overlap_threshold as f64
            })
            .collect();
        for &q in &active {
            info[q].area = area[q];
        }
        let is_selected = {
            let mut s = vec![false; queries];
            for &q in &selected {
                s[q] = true;
            }
            s
        };
        for v in 0..views {
            for (i, &q) in winner[v].iter().enumerate() {
                labels[v][i] = if q != u32::MAX && is_selected[q as usize] {
                    info[q as usize].label.min(254) as u8
                } else {
                    255
                };
            }
        }
        active = selected;
    }
    for q in active {
        info[q].selected = true;
    }
    Panoptic { labels, queries: info }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: PanopticParams = PanopticParams {
        score_thresh: 0.1,
        mask_threshold: 0.25,
        overlap_threshold: 0.5,
        iterations: 2,
    };

    fn logit(p: f32) -> f32 {
        (p / (1.0 - p)).ln()
    }

    /// One view, `h × w` masks given as probabilities, no upsampling.
    fn run(scores: &[(f32, usize)], probs: &[&[f32]], h: usize, w: usize) -> Panoptic {
        let classes = 3;
        let mut cls = vec![logit(0.01); scores.len() * classes];
        for (q, &(s, c)) in scores.iter().enumerate() {
            cls[q * classes + c] = logit(s);
        }
        let masks: Vec<f32> = probs.iter().flat_map(|m| m.iter().map(|&p| logit(p))).collect();
        panoptic_v2(&cls, &masks, (1, scores.len(), classes), (h, w), (h, w), &P)
    }

    #[test]
    fn each_pixel_goes_to_the_highest_score_times_probability() {
        // q0 (score 0.9, class 1) vs q1 (score 0.6, class 2).
        let out =
            run(&[(0.9, 1), (0.6, 2)], &[&[0.8, 0.3, 0.1, 0.6], &[0.6, 0.9, 0.2, 0.95]], 1, 4);
        // pixel 0: 0.72 vs 0.36 → q0; pixel 1: 0.27 vs 0.54 → q1; pixel 2: 0.09 vs 0.12 →
        // q1 but p = 0.2 < 0.25 → void; pixel 3: 0.54 vs 0.57 → q1.
        assert_eq!(out.labels[0], vec![1, 2, 255, 2]);
        assert!(out.queries[0].selected && out.queries[1].selected);
    }

    #[test]
    fn ties_go_to_the_lowest_query_index() {
        let out = run(&[(0.8, 1), (0.8, 2)], &[&[0.7, 0.7], &[0.7, 0.7]], 1, 2);
        assert_eq!(out.labels[0], vec![1, 1]);
        assert!(!out.queries[1].selected, "q1 won nothing");
    }

    #[test]
    fn low_scores_are_dropped_and_mostly_covered_queries_do_not_survive() {
        // q2's score 0.05 ≤ 0.1: never kept. q1 covers 4 pixels at p ≥ 0.5 but wins only 1
        // of them (1/4 < 0.5): it is dropped and its pixel goes void in round 1, then to
        // q0 in round 2 where only q0 competes.
        let out = run(
            &[(0.9, 0), (0.5, 1), (0.05, 2)],
            &[&[0.9, 0.9, 0.9, 0.3], &[0.6, 0.6, 0.6, 0.9], &[1.0, 1.0, 1.0, 1.0]],
            1,
            4,
        );
        assert!(!out.queries[2].kept);
        assert!(!out.queries[1].selected);
        assert_eq!(out.queries[1].mask_area, 4);
        assert_eq!(
            out.labels[0],
            vec![0, 0, 0, 0],
            "round 2: the last pixel has p = 0.3 ≥ 0.25 for q0"
        );
    }

    #[test]
    fn no_query_above_the_score_threshold_means_all_void() {
        let out = run(&[(0.05, 0)], &[&[0.9, 0.9]], 1, 2);
        assert_eq!(out.labels[0], vec![255, 255]);
    }

    #[test]
    fn upsampling_is_bilinear_with_half_pixel_centres() {
        assert_eq!(taps(2, 4), vec![(0, 1, 0.0), (0, 1, 0.25), (0, 1, 0.75), (1, 1, 0.25)]);
    }
}
