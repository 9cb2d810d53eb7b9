//! SAM's automatic mask generator on a point-prompt model, as upstream runs it through
//! SAM3's image predictor: point grid → batched prompts → per mask: predicted-IoU filter,
//! hole filling on the low-resolution logits, stability score on the logits upsampled to
//! the crop, binarisation and box at crop resolution, near-crop-edge filter → box NMS per
//! crop → crop layers with their own NMS → optional small-region cleanup. SAM2's
//! `automatic_mask_generator.py` with SAM3's `SAM2Transforms.postprocess_masks`; each step
//! names its upstream source in `docs/models.md`.
//!
//! Upsampling every mask to the crop would cost a bilinear interpolation per pixel; the
//! counts and the binary mask are computed exactly without most of them: inside a
//! low-resolution quad whose four taps are all above a threshold (or all at or below it)
//! every interpolated pixel is too, so only quads straddling a threshold are interpolated.

use crate::masks::{BitMask, PixelBox};
use projection::Rgb8;

mod holes;
mod resample;

#[cfg(test)]
pub use holes::fill_holes;
use holes::*;
pub use resample::Resampler;
#[cfg(test)]
pub use resample::region_above;
use resample::*;

/// Generator parameters (the `[sam3]` config table).
#[derive(Debug, Clone, PartialEq)]
pub struct AmgParams {
    /// Grid points along x.
    pub points_x: u32,
    /// Grid points along y.
    pub points_y: u32,
    /// Prompts per model call.
    pub batch: usize,
    /// Keep when predicted IoU > this (no filter when ≤ 0, as upstream).
    pub pred_iou_thresh: f32,
    /// Keep when stability ≥ this (no filter when ≤ 0, as upstream).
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
    /// Small-region cleanup area at full resolution (0 = off).
    pub min_region_area: u32,
    /// Fill background components of the low-resolution logits of at most this many cells
    /// (0 = off).
    pub max_hole_area: u32,
    /// Clear foreground components of the low-resolution logits of at most this many cells
    /// (0 = off).
    pub max_sprinkle_area: u32,
    /// Drop a prompt's masks when its object-score logit is ≤ this; `None` = no gate.
    pub object_score_thresh: Option<f32>,
}

/// Low-resolution output of some prompts of a batch, borrowed from the model.
#[derive(Debug, Clone, Copy)]
pub struct Prediction<'a> {
    /// Index, in the points passed to [`Predictor::predict`], of the first prompt here.
    pub first: usize,
    /// Predicted IoU, `n · 3` for `n` prompts.
    pub iou: &'a [f32],
    /// Object-score logit per prompt.
    pub object: &'a [f32],
    /// Side of the square low-resolution logits.
    pub side: usize,
    /// `n · 3 · side²` logits, prompt-major.
    pub logits: &'a [f32],
}

/// A point-prompt segmentation model.
pub trait Predictor {
    /// Encodes a window of the image (stretched to the model's input size).
    fn set_image(&mut self, window: &Rgb8) -> Result<(), String>;
    /// Predicts three masks per point (points in window pixel coordinates) and hands the
    /// result to `sink` without copying it, in one or more consecutive parts.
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

#[cfg(test)]
/// SAM's `calculate_stability_score`: `#(logit > t + offset) / #(logit > t − offset)` in
/// `f32`; NaN when nothing is above `t − offset` (0/0, which no threshold keeps).
pub fn stability_score(logits: &[f32], threshold: f32, offset: f32) -> f32 {
    let hi = logits.iter().filter(|&&l| l > threshold + offset).count();
    let lo = logits.iter().filter(|&&l| l > threshold - offset).count();
    hi as f32 / lo as f32
}

/// IoU of two boxes as torchvision's `nms` computes it for SAM's inclusive boxes: in `f32`,
/// areas `(x1 − x0) · (y1 − y0)`.
pub fn box_iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let area = |r: &[f32; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    inter / (area(a) + area(b) - inter)
}

/// torchvision's `batched_nms` with one class: indices kept, highest score first (a stable
/// sort: ties keep the lower index first), suppressing every later box whose `f32` IoU with
/// a kept one is above `thresh`.
pub fn nms(boxes: &[[f32; 4]], scores: &[f32], thresh: f64) -> Vec<usize> {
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
            if !removed[j] && f64::from(box_iou(&boxes[i], &boxes[j])) > thresh {
                removed[j] = true;
            }
        }
    }
    keep
}

/// Crop windows `[x0, y0, x1, y1)` with their layer, as SAM's `generate_crop_boxes`
/// (x-major within a layer: `product(x0s, y0s)`).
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
        for ix in 0..n {
            for iy in 0..n {
                let x0 = (cw - overlap) * ix;
                let y0 = (ch - overlap) * iy;
                out.push(([x0, y0, (x0 + cw).min(width), (y0 + ch).min(height)], layer + 1));
            }
        }
    }
    out
}

/// A mask that passed every per-mask filter: its box at crop resolution, and the
/// low-resolution cells that decide its pixels (the mask is made only if NMS keeps it).
struct Candidate {
    iou: f32,
    stability: f32,
    point: [f64; 2],
    /// Inclusive box, crop frame.
    bbox: PixelBox,
    /// Side of the low-resolution logits.
    side: usize,
    /// Bounds the cells above `t − offset`.
    region: Region,
    /// Cells `[c0, r0, c1, r1]` (inclusive) copied into `cells`, row-major: the region
    /// with a one-cell border, every tap its quads read.
    stored: Region,
    cells: Vec<f32>,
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

fn box_f32(b: PixelBox) -> [f32; 4] {
    [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32]
}

/// SAM's `is_box_near_crop_edge` for an inclusive box in image coordinates: within `atol`
/// of a crop edge (`≤`, `torch.isclose`) that is not within `atol` of the image edge.
pub fn near_crop_edge(b: &[f32; 4], crop: [u32; 4], image: [u32; 2], atol: f32) -> bool {
    let crop_f = box_f32(crop);
    let img = [0.0, 0.0, image[0] as f32, image[1] as f32];
    (0..4).any(|i| (b[i] - crop_f[i]).abs() <= atol && (b[i] - img[i]).abs() > atol)
}

/// The per-mask steps of one window, with their reusable buffers.
struct MaskFilter<'p> {
    p: &'p AmgParams,
    window: [u32; 4],
    image: [u32; 2],
    resampler: Option<Resampler>,
    scan: Scan,
    runs: RunLabels,
    quads: QuadBuf,
    filled: Vec<f32>,
    scratch: BitMask,
}

impl MaskFilter<'_> {
    /// IoU already passed: hole filling, stability on the upsampled logits, binarisation,
    /// box, crop-edge filter.
    fn candidate(
        &mut self,
        logits: &[f32],
        side: usize,
        iou: f32,
        point: [f64; 2],
    ) -> Option<Candidate> {
        let p = self.p;
        let t = p.mask_threshold;
        let (hi_t, lo_t) = (t + p.stability_offset, t - p.stability_offset);
        self.scan.run(logits, side, t, lo_t);
        let (fg, region) = (self.scan.above_hi, self.scan.above_lo);
        let (h, s) = (p.max_hole_area, p.max_sprinkle_area);
        let (changed, filled) =
            fill_small_cells(logits, side, t, fg, h, s, &mut self.runs, &mut self.filled);
        // Filled cells (t + 10) are above t and t − offset: the boxes grow to hold them
        // (cleared specks only shrink what they bound).
        let union = |b: Option<Region>| match (b, filled) {
            (Some(r), Some(f)) => {
                Some([r[0].min(f[0]), r[1].min(f[1]), r[2].max(f[2]), r[3].max(f[3])])
            }
            (b, f) => b.or(f),
        };
        let (fg, region) = (union(fg), union(region));
        let logits = if changed { &self.filled[..] } else { logits };
        // Cells above t − offset bound everything counted below (offset ≥ 0).
        let region = region?;
        let (ww, wh) = (self.window[2] - self.window[0], self.window[3] - self.window[1]);
        if self.resampler.as_ref().is_none_or(|r| r.side != side) {
            self.resampler = Some(Resampler::new(side, ww, wh));
        }
        let r = self.resampler.as_ref()?;
        let (hi, lo) = r.counts_with(logits, region, hi_t, lo_t, &mut self.quads);
        let stability = hi as f32 / lo as f32;
        // NaN (0/0) is never kept, as upstream's `>=` keeps none.
        if p.stability_thresh > 0.0 && (stability.is_nan() || stability < p.stability_thresh) {
            return None;
        }
        let bbox = r.mask_box(logits, fg?, t)?;
        let [x0, y0] = [self.window[0] as f32, self.window[1] as f32];
        let in_image =
            [bbox[0] as f32 + x0, bbox[1] as f32 + y0, bbox[2] as f32 + x0, bbox[3] as f32 + y0];
        if near_crop_edge(&in_image, self.window, self.image, 20.0) {
            return None;
        }
        let stored = [
            region[0].saturating_sub(1),
            region[1].saturating_sub(1),
            (region[2] + 1).min(side - 1),
            (region[3] + 1).min(side - 1),
        ];
        let mut cells =
            Vec::with_capacity((stored[2] - stored[0] + 1) * (stored[3] - stored[1] + 1));
        for row in stored[1]..=stored[3] {
            cells.extend_from_slice(&logits[row * side + stored[0]..=row * side + stored[2]]);
        }
        Some(Candidate { iou, stability, point, bbox, side, region, stored, cells })
    }
}

impl MaskFilter<'_> {
    /// The image-sized mask of a candidate, from its stored cells (`grid`: a scratch
    /// `side²` buffer; cells outside the stored ones are never read).
    fn mask(&mut self, c: &Candidate, grid: &mut Vec<f32>) -> Option<BitMask> {
        let side = c.side;
        grid.resize(side * side, 0.0);
        let w = c.stored[2] - c.stored[0] + 1;
        for (k, row) in (c.stored[1]..=c.stored[3]).enumerate() {
            grid[row * side + c.stored[0]..row * side + c.stored[0] + w]
                .copy_from_slice(&c.cells[k * w..(k + 1) * w]);
        }
        let (ww, wh) = (self.window[2] - self.window[0], self.window[3] - self.window[1]);
        if self.resampler.as_ref().is_none_or(|r| r.side != side) {
            self.resampler = Some(Resampler::new(side, ww, wh));
        }
        let r = self.resampler.as_ref()?;
        let t = self.p.mask_threshold;
        let (b, m) = r.binarise_with(grid, c.region, t, &mut self.scratch, &mut self.quads)?;
        let mut mask = BitMask::new(self.image[0], self.image[1]);
        mask.paste(&m, self.window[0] + b[0], self.window[1] + b[1]);
        Some(mask)
    }
}

/// Runs the generator on `image`; masks in upstream's order (NMS order: best first per crop,
/// then by the cross-crop NMS).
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
        let mut filter = MaskFilter {
            p,
            window,
            image: [iw, ih],
            resampler: None,
            scan: Scan::default(),
            runs: RunLabels::default(),
            quads: QuadBuf::default(),
            filled: Vec::new(),
            scratch: BitMask::new(ww, wh),
        };
        let cands = window_candidates(predictor, &points, ww, wh, p, &mut filter)?;
        let boxes: Vec<[f32; 4]> = cands.iter().map(|c| box_f32(c.bbox)).collect();
        let scores: Vec<f32> = cands.iter().map(|c| c.iou).collect();
        let mut grid = Vec::new();
        for i in nms(&boxes, &scores, p.box_nms_thresh) {
            let c = &cands[i];
            let mask = filter.mask(c, &mut grid).ok_or("a kept mask came out empty")?;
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
        let boxes: Vec<[f32; 4]> =
            all.iter().map(|(m, _)| box_f32(m.mask.bbox().unwrap_or([0; 4]))).collect();
        let scores: Vec<f32> = all
            .iter()
            .map(|(_, wi)| {
                let b = windows[*wi].0;
                1.0 / ((b[2] - b[0]) as f32 * (b[3] - b[1]) as f32)
            })
            .collect();
        let keep = nms(&boxes, &scores, p.crop_nms_thresh);
        all = keep.into_iter().map(|i| all[i].clone()).collect();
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

/// Prompts the predictor with `points` of one window in batches of `p.batch` and keeps the
/// candidates that pass the per-mask filters (object score, predicted IoU, stability).
fn window_candidates(
    predictor: &mut dyn Predictor,
    points: &[[f64; 2]],
    ww: u32,
    wh: u32,
    p: &AmgParams,
    filter: &mut MaskFilter<'_>,
) -> Result<Vec<Candidate>, String> {
    let mut cands: Vec<Candidate> = Vec::new();
    for chunk in points.chunks(p.batch.max(1)) {
        let mut problem = None;
        predictor.predict(chunk, ww, wh, &mut |pred| {
            let side = pred.side;
            let cells = side * side;
            let n = pred.iou.len() / 3;
            if side == 0
                || pred.first + n > chunk.len()
                || pred.logits.len() < n * 3 * cells
                || (p.object_score_thresh.is_some() && pred.object.len() < n)
            {
                problem = Some(format!(
                    "model returned {} logits, {} IoU values and {} object scores for prompts {}..{} of {}",
                    pred.logits.len(),
                    pred.iou.len(),
                    pred.object.len(),
                    pred.first,
                    pred.first + n,
                    chunk.len()
                ));
                return;
            }
            for pi in 0..n {
                if let Some(t) = p.object_score_thresh
                    && pred.object[pi] <= t
                {
                    continue;
                }
                let point = chunk[pred.first + pi];
                for k in 0..3 {
                    let iou = pred.iou[pi * 3 + k];
                    if p.pred_iou_thresh > 0.0 && (iou.is_nan() || iou <= p.pred_iou_thresh) {
                        continue;
                    }
                    let lg = &pred.logits[(pi * 3 + k) * cells..(pi * 3 + k + 1) * cells];
                    if let Some(c) = filter.candidate(lg, side, iou, point) {
                        cands.push(c);
                    }
                }
            }
        })?;
        if let Some(e) = problem {
            return Err(e);
        }
    }
    Ok(cands)
}

/// SAM's `postprocess_small_regions`: fill holes, then remove islands, smaller than
/// `min_area` (8-connected); masks that changed rank below unchanged ones in the NMS that
/// follows (NMS order out).
pub fn remove_small_regions(
    masks: Vec<GeneratedMask>,
    min_area: u64,
    nms_thresh: f64,
) -> Vec<GeneratedMask> {
    let mut changed = Vec::with_capacity(masks.len());
    let mut cleaned = Vec::with_capacity(masks.len());
    for m in masks {
        let (mask, c1) = crate::masks::fill_small(&m.mask, min_area, true);
        let (mask, c2) = crate::masks::fill_small(&mask, min_area, false);
        if mask.is_empty() {
            continue;
        }
        changed.push(c1 || c2);
        cleaned.push(GeneratedMask { mask, ..m });
    }
    let boxes: Vec<[f32; 4]> =
        cleaned.iter().map(|m| box_f32(m.mask.bbox().unwrap_or([0; 4]))).collect();
    let scores: Vec<f32> = changed.iter().map(|&c| if c { 0.0 } else { 1.0 }).collect();
    nms(&boxes, &scores, nms_thresh).into_iter().map(|i| cleaned[i].clone()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;
    use std::io::Read;

    const SIDE: usize = 288;

    fn vectors_dir() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/sam3_upstream")
    }

    fn expected() -> Value {
        let text = std::fs::read_to_string(vectors_dir().join("expected.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    /// The data of a gzipped little-endian `.npy` of `dtype` (`'<f4'`, `'<i2'`).
    fn npy_gz_bytes(name: &str, dtype: &str) -> Vec<u8> {
        let file = std::fs::File::open(vectors_dir().join(name)).unwrap();
        let mut bytes = Vec::new();
        flate2::read::GzDecoder::new(file).read_to_end(&mut bytes).unwrap();
        assert_eq!(&bytes[..6], b"\x93NUMPY");
        let header = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        let text = std::str::from_utf8(&bytes[10..10 + header]).unwrap();
        assert!(text.contains(&format!("'descr': '{dtype}'")), "{name}: {text}");
        assert!(text.contains("'fortran_order': False"), "{name}: {text}");
        bytes.split_off(10 + header)
    }

    fn npy_gz(name: &str) -> Vec<f32> {
        npy_gz_bytes(name, "<f4")
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    /// A case's logits, stored as `int16` q: logit `(q + 0.5) / 1024`, exact in `f32`.
    fn case(c: usize) -> Vec<f32> {
        let v: Vec<f32> = npy_gz_bytes(&format!("case{c}_logits.npy.gz"), "<i2")
            .chunks_exact(2)
            .map(|b| (f32::from(i16::from_le_bytes([b[0], b[1]])) + 0.5) / 1024.0)
            .collect();
        assert_eq!(v.len(), 3 * SIDE * SIDE);
        v
    }

    fn u64s(v: &Value) -> Vec<u64> {
        v.as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect()
    }

    /// The logits upstream upsamples: hole-filled as configured.
    fn filled(lg: &[f32], hole: u32) -> Vec<f32> {
        let mut out = Vec::new();
        match fill_holes(lg, SIDE, 0.0, hole, 0, &mut out) {
            Some(f) => f.to_vec(),
            None => lg.to_vec(),
        }
    }

    #[test]
    fn holes_are_filled_as_sam3s_predictor_fills_them() {
        let e = expected();
        let mut checked = 0;
        for c in 0..2 {
            let logits = case(c);
            for k in 0..3 {
                let lg = &logits[k * SIDE * SIDE..(k + 1) * SIDE * SIDE];
                let want = u64s(&e["cases"][c]["masks"][k]["lowres"]["filled_cells"]);
                let mut out = Vec::new();
                let got: Vec<u64> = match fill_holes(lg, SIDE, 0.0, 256, 0, &mut out) {
                    Some(f) => {
                        let changed: Vec<u64> =
                            (0..f.len()).filter(|&i| f[i] != lg[i]).map(|i| i as u64).collect();
                        assert!(
                            changed.iter().all(|&i| f[i as usize] == 10.0),
                            "case {c} mask {k}"
                        );
                        changed
                    }
                    None => Vec::new(),
                };
                assert_eq!(got.len(), want.len(), "case {c} mask {k}: filled cells");
                assert_eq!(got, want, "case {c} mask {k}: filled cells");
                checked += usize::from(!want.is_empty());
            }
        }
        // The vectors hold holes of 256 cells (filled) and 257 (kept), border pockets and
        // diagonal-only links: several masks change.
        assert!(checked >= 4, "{checked}");
        // Off means off.
        assert!(fill_holes(&case(0)[..SIDE * SIDE], SIDE, 0.0, 0, 0, &mut Vec::new()).is_none());
    }

    #[test]
    fn sprinkles_go_from_the_original_logits_and_holes_are_8_connected() {
        // A 3×3 positive speck (9 cells) and a hole whose two halves touch only diagonally.
        let s = 16;
        let mut lg = vec![-5.0f32; s * s];
        for r in 2..5 {
            for c in 2..5 {
                lg[r * s + c] = 5.0;
            }
        }
        for r in 7..14 {
            for c in 7..14 {
                lg[r * s + c] = 5.0;
            }
        }
        lg[9 * s + 9] = -5.0;
        lg[10 * s + 10] = -5.0;
        let mut out = Vec::new();
        let f = fill_holes(&lg, s, 0.0, 2, 9, &mut out).unwrap().to_vec();
        assert_eq!(f[9 * s + 9], 10.0);
        assert_eq!(f[10 * s + 10], 10.0, "one 8-connected hole of 2 cells");
        assert_eq!(f[3 * s + 3], -10.0, "the speck of 9 cells goes");
        assert_eq!(f[8 * s + 8], 5.0, "the 47-cell object stays");
        let f = fill_holes(&lg, s, 0.0, 1, 0, &mut out);
        assert!(f.is_none(), "the diagonal pair is one hole of 2 > 1 cells");
    }

    #[test]
    fn upsampling_matches_upstream_values() {
        let e = expected();
        let patches = npy_gz("upsampled_patches.npy.gz");
        let lg = &case(0)[..SIDE * SIDE];
        let mut worst = 0.0f32;
        let entries = e["upsampled_patches"]["entries"].as_array().unwrap();
        // Two sizes × two hole settings: an emptied fixture must not pass.
        assert_eq!(entries.len(), 4, "upsampled patches in expected.json");
        for (pi, entry) in entries.iter().enumerate() {
            let key = entry["key"].as_str().unwrap();
            let (size, hole) = key.trim_start_matches("case0_m0_").split_once("_hole").unwrap();
            let (h, w) = size.split_once('x').unwrap();
            let (h, w): (u32, u32) = (h.parse().unwrap(), w.parse().unwrap());
            let up = Resampler::new(SIDE, w, h).upsample(&filled(lg, hole.parse().unwrap()));
            let [r0, c0] =
                [entry["origin_rc"][0].as_u64().unwrap(), entry["origin_rc"][1].as_u64().unwrap()];
            for r in 0..48 {
                for c in 0..48 {
                    let got = up[((r0 + r) * w as u64 + c0 + c) as usize];
                    let want = patches[pi * 48 * 48 + (r * 48 + c) as usize];
                    worst = worst.max((got - want).abs());
                }
            }
        }
        // Same f32 formula as PyTorch's kernel, up to the order of rounding.
        assert!(worst <= 2e-5, "largest difference {worst}");
    }

    #[test]
    fn stability_boxes_and_masks_at_crop_resolution_match_upstream() {
        let e = expected();
        let mut checked = 0;
        for c in 0..2 {
            let logits = case(c);
            for k in 0..3 {
                let lg = &logits[k * SIDE * SIDE..(k + 1) * SIDE * SIDE];
                for full in e["cases"][c]["masks"][k]["full"].as_array().unwrap() {
                    checked += 1;
                    let (h, w) = (
                        full["size"][0].as_u64().unwrap() as u32,
                        full["size"][1].as_u64().unwrap() as u32,
                    );
                    let hole = full["max_hole_area"].as_f64().unwrap() as u32;
                    let what = format!("case {c} mask {k} at {w}x{h}, holes {hole}");
                    let lg = filled(lg, hole);
                    let r = Resampler::new(SIDE, w, h);
                    let fragile = &full["fragile"];
                    let tol = |key: &str| fragile[key].as_u64().unwrap() as i64;
                    let (hi, lo) = match region_above(&lg, SIDE, -1.0) {
                        Some(region) => r.counts(&lg, region, 1.0, -1.0),
                        None => (0, 0),
                    };
                    let (want_hi, want_lo) =
                        (full["hi"].as_i64().unwrap(), full["lo"].as_i64().unwrap());
                    assert!(
                        (hi as i64 - want_hi).abs() <= tol("hi"),
                        "{what}: hi {hi} vs {want_hi}"
                    );
                    assert!(
                        (lo as i64 - want_lo).abs() <= tol("lo"),
                        "{what}: lo {lo} vs {want_lo}"
                    );
                    if tol("hi") == 0 && tol("lo") == 0 {
                        let want = full["stability"].as_f64().unwrap() as f32;
                        assert_eq!(hi as f32 / lo as f32, want, "{what}: stability");
                    }
                    // The same counts as every pixel interpolated.
                    let up = r.upsample(&lg);
                    assert_eq!(hi, up.iter().filter(|&&v| v > 1.0).count() as u64, "{what}");
                    assert_eq!(lo, up.iter().filter(|&&v| v > -1.0).count() as u64, "{what}");
                    let mut scratch = BitMask::new(w, h);
                    let bin = region_above(&lg, SIDE, -1.0)
                        .and_then(|region| r.binarise(&lg, region, 0.0, &mut scratch));
                    assert!(scratch.is_empty(), "scratch left clean");
                    let want_area = full["area"].as_i64().unwrap();
                    let Some((b, m)) = bin else {
                        assert_eq!(want_area, 0, "{what}");
                        continue;
                    };
                    assert!((m.area() as i64 - want_area).abs() <= tol("area"), "{what}: area");
                    assert_eq!(u64s(&full["box_xyxy"]), b.map(u64::from).to_vec(), "{what}: box");
                    let mut image = BitMask::new(w, h);
                    image.paste(&m, b[0], b[1]);
                    assert_eq!(
                        m.area(),
                        up.iter().filter(|&&v| v > 0.0).count() as u64,
                        "{what}: binarised as interpolated"
                    );
                    if tol("area") == 0 {
                        assert_eq!(
                            crate::masks::rle::encode(&image),
                            full["coco_rle"].as_str().unwrap(),
                            "{what}: RLE"
                        );
                    }
                }
            }
        }
        // Two cases × three masks × three size/hole settings: an emptied fixture must not pass.
        assert_eq!(checked, 18, "masks at crop resolution in expected.json");
    }

    #[test]
    fn stability_of_nothing_is_nan_and_never_kept() {
        assert!(stability_score(&[-5.0; 16], 0.0, 1.0).is_nan());
        assert!(region_above(&[-5.0; 16], 4, -1.0).is_none());
        let logits = [-3.0, -0.5, 0.5, 1.5, 2.5, 0.9];
        // > 1.0: 1.5, 2.5 → 2; > −1.0: −0.5, 0.5, 1.5, 2.5, 0.9 → 5.
        assert!((stability_score(&logits, 0.0, 1.0) - 0.4).abs() < 1e-6);
    }

    #[test]
    fn crop_edge_filter_matches_upstream() {
        let e = &expected()["crop_edge"];
        let crop: Vec<u32> = u64s(&e["crop_box"]).into_iter().map(|v| v as u32).collect();
        let crop = [crop[0], crop[1], crop[2], crop[3]];
        for (b, near) in
            e["boxes_in_crop_frame"].as_array().unwrap().iter().zip(e["near"].as_array().unwrap())
        {
            let v: Vec<f32> =
                b.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
            let in_image = [
                v[0] + crop[0] as f32,
                v[1] + crop[1] as f32,
                v[2] + crop[0] as f32,
                v[3] + crop[1] as f32,
            ];
            assert_eq!(
                near_crop_edge(&in_image, crop, [1024, 512], 20.0),
                near.as_bool().unwrap(),
                "{v:?}"
            );
        }
    }

    #[test]
    fn nms_matches_torchvision() {
        let e = &expected()["nms"];
        let boxes = |v: &Value| -> Vec<[f32; 4]> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|b| {
                    let b: Vec<f32> =
                        b.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
                    [b[0], b[1], b[2], b[3]]
                })
                .collect()
        };
        let floats = |v: &Value| -> Vec<f32> {
            v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()
        };
        let idx = |v: &Value| -> Vec<usize> { u64s(v).into_iter().map(|i| i as usize).collect() };
        let (b, s) = (boxes(&e["boxes"]), floats(&e["scores"]));
        assert_eq!(nms(&b, &s, 0.7), idx(&e["keep@0.700000"]));
        assert_eq!(nms(&b, &s, 1.0 / 3.0), idx(&e["keep@0.333333"]));
        let third = &e["iou_exactly_one_third"];
        assert_eq!(
            nms(&boxes(&third["boxes"]), &floats(&third["scores"]), 1.0 / 3.0),
            idx(&third["keep@0.333333"])
        );
    }

    #[test]
    fn crop_boxes_match_sams_layout() {
        let b = crop_boxes(1024, 512, 1, 512.0 / 1500.0);
        assert_eq!(b[0], ([0, 0, 1024, 512], 0));
        assert_eq!(b.len(), 5);
        // overlap = int(0.3413 · 512 · 1) = 174; crop w = ceil((174 + 1024)/2) = 599, h = 343;
        // x-major as `product(x0s, y0s)`.
        assert_eq!(b[1].0, [0, 0, 599, 343]);
        assert_eq!(b[2].0, [0, 169, 599, 512]);
        assert_eq!(b[3].0, [425, 0, 1024, 343]);
        assert_eq!(b[4].0, [425, 169, 1024, 512]);
    }

    /// Upstream's stub model: a prompt left of the window's middle gets case 0's logits,
    /// others case 1's, whatever the crop.
    struct Cases {
        logits: [Vec<f32>; 2],
        iou: [[f32; 3]; 2],
    }

    impl Predictor for Cases {
        fn set_image(&mut self, _: &Rgb8) -> Result<(), String> {
            Ok(())
        }
        fn predict(
            &mut self,
            points: &[[f64; 2]],
            w: u32,
            _: u32,
            sink: &mut dyn FnMut(Prediction<'_>),
        ) -> Result<(), String> {
            // One part per prompt, as a graph with a prompt axis of 1 would answer.
            for (i, p) in points.iter().enumerate() {
                let c = usize::from(p[0] * 1008.0 / w as f64 >= 504.0);
                sink(Prediction {
                    first: i,
                    iou: &self.iou[c],
                    object: &[-3.0],
                    side: SIDE,
                    logits: &self.logits[c],
                });
            }
            Ok(())
        }
    }

    #[test]
    fn the_generator_matches_upstreams_amg_end_to_end() {
        let e = expected();
        let mut stub =
            Cases { logits: [case(0), case(1)], iou: [[0.86, 0.93, 0.97], [0.83, 0.95, 0.78]] };
        let img = Rgb8::filled(1024, 512, [0; 3]);
        let runs = e["amg"].as_array().unwrap();
        // Crop layers × hole settings: an emptied fixture must not pass.
        assert_eq!(runs.len(), 4, "generator runs in expected.json");
        for run in runs {
            let p = AmgParams {
                points_x: 2,
                points_y: 1,
                crop_layers: run["crop_n_layers"].as_u64().unwrap() as u32,
                max_hole_area: run["max_hole_area"].as_f64().unwrap() as u32,
                stability_thresh: 0.95,
                ..params()
            };
            let what = format!("crop layers {}, holes {}", p.crop_layers, p.max_hole_area);
            let out = generate(&mut stub, &img, &p).unwrap();
            let want = run["masks"].as_array().unwrap();
            assert_eq!(out.len(), want.len(), "{what}");
            for (i, (m, w)) in out.iter().zip(want).enumerate() {
                let what = format!("{what}, mask {i}");
                assert_eq!(
                    crate::masks::rle::encode(&m.mask),
                    w["segmentation"].as_str().unwrap(),
                    "{what}"
                );
                assert_eq!(m.mask.area(), w["area"].as_u64().unwrap(), "{what}");
                // Upstream's record gives w = x1 − x0 of the inclusive box.
                let b = m.mask.bbox().unwrap();
                let want_b: Vec<u32> = w["bbox_xywh"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap() as u32)
                    .collect();
                assert_eq!([b[0], b[1], b[2] - b[0], b[3] - b[1]].to_vec(), want_b, "{what}");
                assert_eq!(m.predicted_iou, w["predicted_iou"].as_f64().unwrap() as f32, "{what}");
                assert_eq!(
                    m.stability_score,
                    w["stability_score"].as_f64().unwrap() as f32,
                    "{what}"
                );
                let pt = &w["point_coords"][0];
                assert_eq!(m.point, [pt[0].as_f64().unwrap(), pt[1].as_f64().unwrap()], "{what}");
                let cb: Vec<u32> = w["crop_box_xywh"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap() as u32)
                    .collect();
                let c = m.crop_box;
                assert_eq!([c[0], c[1], c[2] - c[0], c[3] - c[1]].to_vec(), cb, "{what}");
            }
        }
    }

    /// A predictor that answers every point with the disc of radius `r` cells around it.
    struct Disc {
        side: usize,
        r: f64,
    }

    impl Predictor for Disc {
        fn set_image(&mut self, _: &Rgb8) -> Result<(), String> {
            Ok(())
        }
        fn predict(
            &mut self,
            points: &[[f64; 2]],
            w: u32,
            h: u32,
            sink: &mut dyn FnMut(Prediction<'_>),
        ) -> Result<(), String> {
            let s = self.side;
            let mut logits = Vec::new();
            for p in points {
                let (cx, cy) = (p[0] / w as f64 * s as f64, p[1] / h as f64 * s as f64);
                for k in 0..3 {
                    // Outputs 0 and 1 are the same disc (a duplicate for NMS); 2 is larger.
                    let r = self.r * if k == 2 { 1.5 } else { 1.0 };
                    for i in 0..s * s {
                        let (x, y) = ((i % s) as f64 + 0.5, (i / s) as f64 + 0.5);
                        logits.push((8.0 * (r - (x - cx).hypot(y - cy))) as f32);
                    }
                }
            }
            let iou: Vec<f32> = points.iter().flat_map(|_| [0.9, 0.95, 0.85]).collect();
            let object = vec![5.0; points.len()];
            sink(Prediction { first: 0, iou: &iou, object: &object, side: s, logits: &logits });
            Ok(())
        }
    }

    fn params() -> AmgParams {
        AmgParams {
            points_x: 4,
            points_y: 2,
            batch: 3,
            pred_iou_thresh: 0.8,
            stability_thresh: 0.5,
            stability_offset: 1.0,
            mask_threshold: 0.0,
            box_nms_thresh: 0.7,
            crop_layers: 0,
            crop_nms_thresh: 0.7,
            crop_overlap_ratio: 512.0 / 1500.0,
            crop_points_downscale: 1,
            min_region_area: 0,
            max_hole_area: 0,
            max_sprinkle_area: 0,
            object_score_thresh: None,
        }
    }

    #[test]
    fn generator_filters_by_iou_and_dedupes_nested_outputs() {
        let img = Rgb8::filled(64, 32, [0; 3]);
        let out = generate(&mut Disc { side: 32, r: 2.0 }, &img, &params()).unwrap();
        // 8 points × 3 outputs pass IoU > 0.8; the identical outputs 0 and 1 collapse in NMS
        // (IoU 1 > 0.7), the larger disc stays (box IoU 16/36 < 0.7): two masks per point.
        assert_eq!(out.len(), 16);
        for m in &out {
            assert!(m.predicted_iou > 0.8);
            let b = m.mask.bbox().unwrap();
            let cx = (b[0] + b[2]) as f64 / 2.0;
            assert!((cx - m.point[0]).abs() < 3.0, "{b:?} vs {:?}", m.point);
        }
        let mut pts: Vec<_> = out.iter().map(|m| (m.point[0] as i64, m.point[1] as i64)).collect();
        pts.sort();
        pts.dedup();
        assert_eq!(pts.len(), 8, "every grid point yields masks");
        // Raising the IoU threshold above output 2's 0.85 leaves one mask per point.
        let p = AmgParams { pred_iou_thresh: 0.86, ..params() };
        assert_eq!(generate(&mut Disc { side: 32, r: 2.0 }, &img, &p).unwrap().len(), 8);
        // The object-score gate drops nothing unless asked to, and then everything here
        // (the disc model's object score is 5).
        let p = AmgParams { object_score_thresh: Some(5.0), ..params() };
        assert!(generate(&mut Disc { side: 32, r: 2.0 }, &img, &p).unwrap().is_empty());
    }

    #[test]
    fn upsampled_masks_follow_the_low_resolution_shape() {
        let img = Rgb8::filled(128, 64, [0; 3]);
        let mut p = params();
        p.points_x = 1;
        p.points_y = 1;
        let out = generate(&mut Disc { side: 32, r: 6.0 }, &img, &p).unwrap();
        let best = out.iter().max_by(|a, b| a.predicted_iou.total_cmp(&b.predicted_iou)).unwrap();
        // Output 1 (IoU 0.95): radius 6 cells of 4 px (x) and 2 px (y), an ellipse with
        // semi-axes 24 and 12 px.
        let area = best.mask.area() as f64;
        let want = std::f64::consts::PI * 24.0 * 12.0;
        assert!((area - want).abs() / want < 0.08, "{area} vs {want}");
    }

    proptest::proptest! {
        #[test]
        fn filling_agrees_with_labelling_the_whole_grid(
            side in 3usize..20,
            cells in proptest::collection::vec(0u8..10, 20 * 20),
            block in (0usize..20, 0usize..20, 1usize..20, 1usize..20),
            specks in proptest::bool::ANY,
            hole in 0u32..60,
            sprinkle in 0u32..8,
        ) {
            // A block of foreground with holes (anywhere, touching borders or not), and
            // sometimes specks outside it (then its box nearly fills the grid).
            let (r0, c0, h, w) = (block.0 % side, block.1 % side, block.2, block.3);
            let lg: Vec<f32> = (0..side * side)
                .map(|i| {
                    let (r, c) = (i / side, i % side);
                    let inside = (r0..r0 + h).contains(&r) && (c0..c0 + w).contains(&c);
                    let fg = if inside { cells[i] != 0 } else { specks && cells[i] > 8 };
                    if fg { 3.0 } else { -3.0 }
                })
                .collect();
            // The reference: masks::components on the whole grid, 8-connected.
            let grid = |fg: bool| {
                let mut m = BitMask::new(side as u32, side as u32);
                for (i, &v) in lg.iter().enumerate() {
                    if (v > 0.0) == fg {
                        m.set((i % side) as u32, (i / side) as u32);
                    }
                }
                crate::masks::components(&m)
            };
            let (bg_labels, bg_sizes) = grid(false);
            let (fg_labels, fg_sizes) = grid(true);
            let want: Vec<f32> = (0..side * side)
                .map(|i| {
                    let (b, f) = (bg_labels[i], fg_labels[i]);
                    if hole > 0 && b > 0 && bg_sizes[b as usize - 1] <= u64::from(hole) {
                        10.0
                    } else if sprinkle > 0 && f > 0 && fg_sizes[f as usize - 1] <= u64::from(sprinkle) {
                        -10.0
                    } else {
                        lg[i]
                    }
                })
                .collect();
            let mut out = Vec::new();
            let got = fill_holes(&lg, side, 0.0, hole, sprinkle, &mut out).map_or(lg.clone(), <[f32]>::to_vec);
            proptest::prop_assert_eq!(got, want);
        }

        #[test]
        fn counting_by_quads_equals_interpolating_every_pixel(
            side in 2usize..24,
            w in 1u32..90,
            h in 1u32..60,
            cells in proptest::collection::vec(-24i32..24, 24 * 24),
        ) {
            // Logits on a 1/8 grid: taps equal to a threshold happen, rounding ties do not.
            let lg: Vec<f32> = cells[..side * side].iter().map(|&v| v as f32 / 8.0).collect();
            let r = Resampler::new(side, w, h);
            let up = r.upsample(&lg);
            proptest::prop_assert_eq!(up.len(), (w * h) as usize);
            for (hi, lo) in [(1.0f32, -1.0f32), (0.5, 0.5), (2.0, 0.0)] {
                let want = (
                    up.iter().filter(|&&v| v > hi).count() as u64,
                    up.iter().filter(|&&v| v > lo).count() as u64,
                );
                let got = region_above(&lg, side, lo).map_or((0, 0), |g| r.counts(&lg, g, hi, lo));
                proptest::prop_assert_eq!(got, want);
                let mut scratch = BitMask::new(w, h);
                let bin = region_above(&lg, side, lo).and_then(|g| r.binarise(&lg, g, lo, &mut scratch));
                proptest::prop_assert_eq!(bin.as_ref().map_or(0, |(_, m)| m.area()), want.1);
                let bbox = region_above(&lg, side, lo).and_then(|g| r.mask_box(&lg, g, lo));
                proptest::prop_assert_eq!(bbox, bin.map(|(b, _)| b));
            }
        }
    }
}
