//! The mask generator as it was at commit 9fbff94 (before the upstream-parity work), kept
//! verbatim apart from its imports, tests and unused `stability_score` so that `cargo bench --bench amg` times the
//! old and the new path in one run. Not used by curate.
//!
//! SAM's automatic mask generator on a point-prompt model: point grid → batched prompts →
//! predicted-IoU and stability filters → boxes → box NMS → upsampling of survivors → crop
//! layers with their own NMS → optional small-region cleanup. Ported from the SAM/SAM2
//! `automatic_mask_generator.py` algorithm (docs/models.md, "The mask generator, as upstream"); filters run on
//! the model's low-resolution logits and only NMS survivors are upsampled, the usual speed
//! trade-off (boxes are therefore known to within one low-resolution cell).

use curate::api::{BitMask, PixelBox};
use projection::Rgb8;

/// Generator parameters (the `[sam3]` config table).
#[derive(Debug, Clone, PartialEq)]
pub struct AmgParams {
    /// Grid points along x.
    pub points_x: u32,
    /// Grid points along y.
    pub points_y: u32,
    /// Prompts per model call.
    pub batch: usize,
    /// Keep when predicted IoU > this.
    pub pred_iou_thresh: f32,
    /// Keep when stability ≥ this.
    pub stability_thresh: f32,
    /// Stability offset on the logits.
    pub stability_offset: f32,
    /// Logit threshold of a mask.
    pub mask_threshold: f32,
    /// Box NMS threshold.
    pub box_nms_thresh: f64,
    /// Extra crop layers.
    pub crop_layers: u32,
    /// NMS threshold across crops.
    pub crop_nms_thresh: f64,
    /// Overlap ratio of crop windows.
    pub crop_overlap_ratio: f64,
    /// Point downscale per layer.
    pub crop_points_downscale: u32,
    /// Small-region cleanup area (0 = off).
    pub min_region_area: u32,
    /// Keep when the object-score logit > this.
    pub object_score_thresh: f32,
}

/// Low-resolution output of one batch of prompts, borrowed from the model.
#[derive(Debug, Clone, Copy)]
pub struct Prediction<'a> {
    /// Predicted IoU, `P · 3`.
    pub iou: &'a [f32],
    /// Object-score logit per prompt.
    pub object: &'a [f32],
    /// Side of the square low-resolution logits.
    pub side: usize,
    /// `P · 3 · side²` logits, prompt-major.
    pub logits: &'a [f32],
}

/// A point-prompt segmentation model.
pub trait Predictor {
    /// Encodes a window of the image (stretched to the model's input size).
    fn set_image(&mut self, window: &Rgb8) -> Result<(), String>;
    /// Predicts three masks per point (points in window pixel coordinates) and hands the
    /// result to `sink` without copying it.
    fn predict(
        &mut self,
        points: &[[f64; 2]],
        window_w: u32,
        window_h: u32,
        sink: &mut dyn FnMut(Prediction<'_>),
    ) -> Result<(), String>;
}

/// One mask of the generator's output.
#[derive(Debug, Clone)]
pub struct GeneratedMask {
    /// The mask at the image size.
    pub mask: BitMask,
    /// Predicted IoU.
    pub predicted_iou: f32,
    /// Stability score.
    pub stability_score: f32,
    /// The prompt point, image pixels.
    pub point: [f64; 2],
    /// The crop window `[x0, y0, x1, y1)` the mask came from.
    pub crop_box: [u32; 4],
}

/// IoU of two inclusive boxes, with areas as torchvision computes them for SAM's inclusive
/// boxes: `(x1 − x0) · (y1 − y0)`.
pub fn box_iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let area = |r: &[f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = area(a) + area(b) - inter;
    if union <= 0.0 { 0.0 } else { inter / union }
}

/// Greedy NMS: indices kept, highest score first (ties: lower index first), suppressing
/// every later box whose IoU with a kept one is above `thresh` (torchvision semantics).
pub fn nms(boxes: &[[f64; 4]], scores: &[f64], thresh: f64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    let mut keep: Vec<usize> = Vec::new();
    let mut removed = vec![false; boxes.len()];
    for (pos, &i) in order.iter().enumerate() {
        if removed[i] {
            continue;
        }
        keep.push(i);
        for &j in &order[pos + 1..] {
            if !removed[j] && box_iou(&boxes[i], &boxes[j]) > thresh {
                removed[j] = true;
            }
        }
    }
    keep
}

/// Crop windows `[x0, y0, x1, y1)` with their layer, as SAM's `generate_crop_boxes`.
pub fn crop_boxes(
    width: u32,
    height: u32,
    layers: u32,
    overlap_ratio: f64,
) -> Vec<([u32; 4], u32)> {
    let mut out = vec![([0, 0, width, height], 0)];
    let short = width.min(height) as f64;
    for layer in 0..layers {
        let n = 1u32 << (layer + 1);
        let overlap = (overlap_ratio * short * (2.0 / n as f64)) as u32;
        let cw = ((overlap * (n - 1)) as f64 + width as f64) / n as f64;
        let ch = ((overlap * (n - 1)) as f64 + height as f64) / n as f64;
        let (cw, ch) = (cw.ceil() as u32, ch.ceil() as u32);
        for iy in 0..n {
            for ix in 0..n {
                let x0 = (cw - overlap) * ix;
                let y0 = (ch - overlap) * iy;
                out.push(([x0, y0, (x0 + cw).min(width), (y0 + ch).min(height)], layer + 1));
            }
        }
    }
    out
}

/// A candidate before upsampling: low-resolution logits kept around its positive cells.
struct Candidate {
    iou: f32,
    stability: f32,
    point: [f64; 2],
    /// Box in window pixels (inclusive), from the low-resolution mask.
    bbox: [f64; 4],
    /// Region of stored cells `[c0, r0, c1, r1]` inclusive.
    region: [usize; 4],
    /// Logits of the region, quantised to 1/256.
    logits: Vec<i16>,
}

fn quantise(l: f32) -> i16 {
    (l * 256.0).round().clamp(i16::MIN as f32, i16::MAX as f32) as i16
}

/// Extracts one window of the image.
fn window_of(image: &Rgb8, b: [u32; 4]) -> Rgb8 {
    let (w, h) = (b[2] - b[0], b[3] - b[1]);
    if (b[0], b[1], w, h) == (0, 0, image.width(), image.height()) {
        return image.clone();
    }
    let mut out = Rgb8::filled(w, h, [0; 3]);
    for y in 0..h {
        for x in 0..w {
            out.set_pixel(x, y, image.pixel(b[0] + x, b[1] + y));
        }
    }
    out
}

/// Upsamples a candidate's logits (bilinear, half-pixel centres as `F.interpolate` with
/// `align_corners=False`) to the window and thresholds them into an image-sized mask.
fn upsample(
    c: &Candidate,
    side: usize,
    window: [u32; 4],
    image_w: u32,
    image_h: u32,
    threshold: f32,
) -> BitMask {
    let (ww, wh) = ((window[2] - window[0]) as f64, (window[3] - window[1]) as f64);
    let (sx, sy) = (side as f64 / ww, side as f64 / wh);
    let [c0, r0, c1, r1] = c.region;
    let rw = c1 - c0 + 1;
    let at = |col: usize, row: usize| -> f32 {
        if col < c0 || col > c1 || row < r0 || row > r1 {
            return f32::NEG_INFINITY;
        }
        c.logits[(row - r0) * rw + (col - c0)] as f32 / 256.0
    };
    let mut mask = BitMask::new(image_w, image_h);
    // Window pixels whose taps can reach a stored cell.
    let px0 = (((c0 as f64) / sx).floor() as i64 - 1).max(0) as u32;
    let px1 = ((((c1 + 1) as f64) / sx).ceil() as u32 + 1).min(ww as u32);
    let py0 = (((r0 as f64) / sy).floor() as i64 - 1).max(0) as u32;
    let py1 = ((((r1 + 1) as f64) / sy).ceil() as u32 + 1).min(wh as u32);
    let tap = |dst: u32, scale: f64| {
        let src = ((dst as f64 + 0.5) * scale - 0.5).max(0.0);
        let i0 = (src.floor() as usize).min(side - 1);
        let i1 = (i0 + 1).min(side - 1);
        (i0, i1, (src - i0 as f64) as f32)
    };
    let cols: Vec<(usize, usize, f32)> = (px0..px1).map(|x| tap(x, sx)).collect();
    for y in py0..py1 {
        let (y0, y1, fy) = tap(y, sy);
        for (k, &(x0, x1, fx)) in cols.iter().enumerate() {
            let (a, b, cc, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
            if a == f32::NEG_INFINITY
                && b == f32::NEG_INFINITY
                && cc == f32::NEG_INFINITY
                && d == f32::NEG_INFINITY
            {
                continue;
            }
            let lift = |v: f32| if v == f32::NEG_INFINITY { -1e4 } else { v };
            let top = lift(a) * (1.0 - fx) + lift(b) * fx;
            let bottom = lift(cc) * (1.0 - fx) + lift(d) * fx;
            if top * (1.0 - fy) + bottom * fy > threshold {
                mask.set(window[0] + px0 + k as u32, window[1] + y);
            }
        }
    }
    mask
}

fn inclusive_box_f64(b: PixelBox) -> [f64; 4] {
    [b[0] as f64, b[1] as f64, b[2] as f64, b[3] as f64]
}

/// SAM's `is_box_near_crop_edge`: near a crop edge (within `atol`) that is not an image edge.
fn near_crop_edge(b: &[f64; 4], crop: [u32; 4], image: [u32; 2], atol: f64) -> bool {
    let crop_f = [crop[0] as f64, crop[1] as f64, crop[2] as f64, crop[3] as f64];
    let img = [0.0, 0.0, image[0] as f64, image[1] as f64];
    (0..4).any(|i| (b[i] - crop_f[i]).abs() <= atol && (b[i] - img[i]).abs() > atol)
}

/// Filters one low-resolution mask by stability and keeps its logits around its positive
/// cells.
fn candidate(
    lg: &[f32],
    side: usize,
    iou: f32,
    point: [f64; 2],
    ww: u32,
    wh: u32,
    p: &AmgParams,
) -> Option<Candidate> {
    // One pass for the stability counts and the box: this runs for every output of every
    // prompt, so it is the generator's hot loop.
    let t = p.mask_threshold;
    let (hi_t, lo_t) = (t + p.stability_offset, t - p.stability_offset);
    let (mut hi, mut lo) = (0usize, 0usize);
    let (mut c0, mut r0, mut c1, mut r1) = (usize::MAX, usize::MAX, 0, 0);
    for (r, row) in lg.chunks_exact(side).enumerate() {
        // Plain counts vectorise; the box is found only in rows that have positives.
        let (mut h, mut l, mut n) = (0u32, 0u32, 0u32);
        for &v in row {
            h += u32::from(v > hi_t);
            l += u32::from(v > lo_t);
            n += u32::from(v > t);
        }
        hi += h as usize;
        lo += l as usize;
        if n > 0 {
            let first = row.iter().position(|&v| v > t).unwrap_or(0);
            let last = row.iter().rposition(|&v| v > t).unwrap_or(0);
            c0 = c0.min(first);
            c1 = c1.max(last);
            r0 = r0.min(r);
            r1 = r;
        }
    }
    let stability = if lo == 0 { 0.0 } else { hi as f32 / lo as f32 };
    if stability < p.stability_thresh || c0 == usize::MAX {
        return None;
    }
    let (sx, sy) = (ww as f64 / side as f64, wh as f64 / side as f64);
    let bbox = [
        (c0 as f64 * sx).floor(),
        (r0 as f64 * sy).floor(),
        ((c1 + 1) as f64 * sx).ceil() - 1.0,
        ((r1 + 1) as f64 * sy).ceil() - 1.0,
    ];
    let region = [
        c0.saturating_sub(1),
        r0.saturating_sub(1),
        (c1 + 1).min(side - 1),
        (r1 + 1).min(side - 1),
    ];
    let rw = region[2] - region[0] + 1;
    let mut logits = Vec::with_capacity(rw * (region[3] - region[1] + 1));
    for r in region[1]..=region[3] {
        logits.extend(
            lg[r * side + region[0]..r * side + region[0] + rw].iter().map(|&l| quantise(l)),
        );
    }
    Some(Candidate { iou, stability, point, bbox, region, logits })
}

/// Runs the generator on `image`.
pub fn generate(
    predictor: &mut dyn Predictor,
    image: &Rgb8,
    p: &AmgParams,
) -> Result<Vec<GeneratedMask>, String> {
    let (iw, ih) = (image.width(), image.height());
    let windows = crop_boxes(iw, ih, p.crop_layers, p.crop_overlap_ratio);
    let mut all: Vec<(GeneratedMask, usize)> = Vec::new();
    for (wi, &(window, layer)) in windows.iter().enumerate() {
        let (ww, wh) = (window[2] - window[0], window[3] - window[1]);
        predictor.set_image(&window_of(image, window))?;
        let ds = p.crop_points_downscale.max(1).pow(layer);
        let (nx, ny) = ((p.points_x / ds).max(1), (p.points_y / ds).max(1));
        let points: Vec<[f64; 2]> = (0..ny)
            .flat_map(|j| {
                (0..nx).map(move |i| {
                    [
                        (i as f64 + 0.5) / nx as f64 * ww as f64,
                        (j as f64 + 0.5) / ny as f64 * wh as f64,
                    ]
                })
            })
            .collect();
        let mut cands: Vec<Candidate> = Vec::new();
        let mut side = 0;
        for chunk in points.chunks(p.batch.max(1)) {
            let mut problem = None;
            predictor.predict(chunk, ww, wh, &mut |pred| {
                side = pred.side;
                let cells = side * side;
                if pred.logits.len() < chunk.len() * 3 * cells || pred.iou.len() < chunk.len() * 3 {
                    problem = Some(format!(
                        "model returned {} logits and {} IoU values for {} prompts",
                        pred.logits.len(),
                        pred.iou.len(),
                        chunk.len()
                    ));
                    return;
                }
                for (pi, point) in chunk.iter().enumerate() {
                    if pred.object.get(pi).is_some_and(|&o| o <= p.object_score_thresh) {
                        continue;
                    }
                    for k in 0..3 {
                        let iou = pred.iou[pi * 3 + k];
                        if iou <= p.pred_iou_thresh {
                            continue;
                        }
                        let lg = &pred.logits[(pi * 3 + k) * cells..(pi * 3 + k + 1) * cells];
                        if let Some(c) = candidate(lg, side, iou, *point, ww, wh, p) {
                            cands.push(c);
                        }
                    }
                }
            })?;
            if let Some(e) = problem {
                return Err(e);
            }
        }
        let boxes: Vec<[f64; 4]> = cands.iter().map(|c| c.bbox).collect();
        let scores: Vec<f64> = cands.iter().map(|c| c.iou as f64).collect();
        for i in nms(&boxes, &scores, p.box_nms_thresh) {
            let c = &cands[i];
            let mask = upsample(c, side, window, iw, ih, p.mask_threshold);
            let Some(b) = mask.bbox() else { continue };
            if layer > 0 && near_crop_edge(&inclusive_box_f64(b), window, [iw, ih], 20.0) {
                continue;
            }
            let point = [c.point[0] + window[0] as f64, c.point[1] + window[1] as f64];
            all.push((
                GeneratedMask {
                    mask,
                    predicted_iou: c.iou,
                    stability_score: c.stability,
                    point,
                    crop_box: window,
                },
                wi,
            ));
        }
    }
    if windows.len() > 1 {
        // Across crops prefer masks from smaller crops (SAM: score = 1 / crop area).
        let boxes: Vec<[f64; 4]> =
            all.iter().map(|(m, _)| inclusive_box_f64(m.mask.bbox().unwrap_or([0; 4]))).collect();
        let scores: Vec<f64> = all
            .iter()
            .map(|(_, wi)| {
                let b = windows[*wi].0;
                1.0 / ((b[2] - b[0]) as f64 * (b[3] - b[1]) as f64)
            })
            .collect();
        let keep = nms(&boxes, &scores, p.crop_nms_thresh);
        let mut keep_sorted = keep;
        keep_sorted.sort_unstable();
        all = keep_sorted.into_iter().map(|i| all[i].clone()).collect();
    }
    let mut out: Vec<GeneratedMask> = all.into_iter().map(|(m, _)| m).collect();
    if p.min_region_area > 0 {
        out = remove_small_regions(
            out,
            p.min_region_area as u64,
            p.box_nms_thresh.max(p.crop_nms_thresh),
        );
    }
    Ok(out)
}

/// SAM's `postprocess_small_regions`: fill holes, then remove islands, smaller than
/// `min_area` (8-connected); masks that changed rank below unchanged ones in the NMS that
/// follows.
pub fn remove_small_regions(
    masks: Vec<GeneratedMask>,
    min_area: u64,
    nms_thresh: f64,
) -> Vec<GeneratedMask> {
    let mut changed = Vec::with_capacity(masks.len());
    let mut cleaned = Vec::with_capacity(masks.len());
    for m in masks {
        let (mask, c1) = curate::api::fill_small(&m.mask, min_area, true);
        let (mask, c2) = curate::api::fill_small(&mask, min_area, false);
        if mask.is_empty() {
            continue;
        }
        changed.push(c1 || c2);
        cleaned.push(GeneratedMask { mask, ..m });
    }
    let boxes: Vec<[f64; 4]> =
        cleaned.iter().map(|m| inclusive_box_f64(m.mask.bbox().unwrap_or([0; 4]))).collect();
    let scores: Vec<f64> = changed.iter().map(|&c| if c { 0.0 } else { 1.0 }).collect();
    let mut keep = nms(&boxes, &scores, nms_thresh);
    keep.sort_unstable();
    keep.into_iter().map(|i| cleaned[i].clone()).collect()
}
