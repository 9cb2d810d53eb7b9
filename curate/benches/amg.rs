//! CPU milliseconds per panorama of the SAM mask-generator post-processing, model time
//! excluded: a 32×32 grid (1024 prompts, 16 batches of 64, three masks each) on a 1024×512
//! panorama, with both seam passes, then RLE encoding of the kept masks.
//!
//! The predictor hands out precomputed 288² logits (discs and wide bands of varied sizes,
//! like a room's objects and walls), so only the generator's own work is timed. Two paths
//! in one run: `before_9fbff94` is the generator as it was (filters on the 288² logits,
//! only NMS survivors upsampled; `amg_9fbff94.rs`), `after` the current one (hole filling,
//! stability on the logits upsampled to the panorama, boxes from the full-resolution mask,
//! as upstream).

#[path = "amg_9fbff94.rs"]
mod amg_9fbff94;

use criterion::{Criterion, criterion_group, criterion_main};
use curate::api::rle;
use curate::api::{AmgParams, GeneratedMask, Prediction, Predictor, generate};
use curate::api::{merge_seam, roll_left};
use projection::Rgb8;
use std::hint::black_box;

const SIDE: usize = 288;

struct Canned {
    batches: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)>,
    next: usize,
}

fn canned(points: usize) -> Canned {
    // Two distinct batch buffers, alternated: objects of radius 4..40 cells, every fifth
    // prompt a wide band (a wall).
    let batches = (0..2)
        .map(|b| {
            let mut logits = Vec::with_capacity(points * 3 * SIDE * SIDE);
            for p in 0..points {
                let seed = (p * 7919 + b * 104729) as f64;
                let (cx, cy) =
                    ((seed * 0.618).fract() * SIDE as f64, (seed * 0.414).fract() * SIDE as f64);
                let r = 4.0 + (seed * 0.271).fract() * 36.0;
                for k in 0..3 {
                    let rk = r * (1.0 + 0.3 * k as f64);
                    for i in 0..SIDE * SIDE {
                        let (x, y) = ((i % SIDE) as f64 + 0.5, (i / SIDE) as f64 + 0.5);
                        let v = if p % 5 == 0 {
                            rk - (y - cy).abs() * 3.0
                        } else {
                            rk - (x - cx).hypot(y - cy)
                        };
                        logits.push((v * 2.0) as f32);
                    }
                }
            }
            let iou: Vec<f32> =
                (0..points).flat_map(|p| [0.85 + 0.001 * (p % 50) as f32, 0.93, 0.81]).collect();
            (logits, iou, vec![4.0; points])
        })
        .collect();
    Canned { batches, next: 0 }
}

impl Predictor for Canned {
    fn set_image(&mut self, _: &Rgb8) -> Result<(), String> {
        Ok(())
    }
    fn predict(
        &mut self,
        points: &[[f64; 2]],
        _: u32,
        _: u32,
        sink: &mut dyn FnMut(Prediction<'_>),
    ) -> Result<(), String> {
        let (l, i, o) = &self.batches[self.next % 2];
        self.next += 1;
        let n = points.len();
        sink(Prediction {
            first: 0,
            iou: &i[..n * 3],
            object: &o[..n],
            side: SIDE,
            logits: &l[..n * 3 * SIDE * SIDE],
        });
        Ok(())
    }
}

impl amg_9fbff94::Predictor for Canned {
    fn set_image(&mut self, _: &Rgb8) -> Result<(), String> {
        Ok(())
    }
    fn predict(
        &mut self,
        points: &[[f64; 2]],
        _: u32,
        _: u32,
        sink: &mut dyn FnMut(amg_9fbff94::Prediction<'_>),
    ) -> Result<(), String> {
        let (l, i, o) = &self.batches[self.next % 2];
        self.next += 1;
        let n = points.len();
        sink(amg_9fbff94::Prediction {
            iou: &i[..n * 3],
            object: &o[..n],
            side: SIDE,
            logits: &l[..n * 3 * SIDE * SIDE],
        });
        Ok(())
    }
}

fn params() -> AmgParams {
    AmgParams {
        points_x: 32,
        points_y: 32,
        batch: 64,
        pred_iou_thresh: 0.8,
        stability_thresh: 0.95,
        stability_offset: 1.0,
        mask_threshold: 0.0,
        box_nms_thresh: 0.7,
        crop_layers: 0,
        crop_nms_thresh: 0.7,
        crop_overlap_ratio: 512.0 / 1500.0,
        crop_points_downscale: 1,
        min_region_area: 0,
        max_hole_area: 256,
        max_sprinkle_area: 0,
        object_score_thresh: None,
    }
}

fn params_9fbff94() -> amg_9fbff94::AmgParams {
    let p = params();
    amg_9fbff94::AmgParams {
        points_x: p.points_x,
        points_y: p.points_y,
        batch: p.batch,
        pred_iou_thresh: p.pred_iou_thresh,
        stability_thresh: p.stability_thresh,
        stability_offset: p.stability_offset,
        mask_threshold: p.mask_threshold,
        box_nms_thresh: p.box_nms_thresh,
        crop_layers: p.crop_layers,
        crop_nms_thresh: p.crop_nms_thresh,
        crop_overlap_ratio: p.crop_overlap_ratio,
        crop_points_downscale: p.crop_points_downscale,
        min_region_area: p.min_region_area,
        object_score_thresh: 0.0,
    }
}

/// Both seam passes, the seam merge and COCO RLE of what is kept: what the stage does.
fn two_passes(img: &Rgb8, mut pass: impl FnMut(&Rgb8) -> Vec<GeneratedMask>) -> usize {
    let direct = pass(img);
    let rolled_img = roll_left(img, 512);
    let rolled: Vec<_> = pass(&rolled_img)
        .into_iter()
        .map(|mut m| {
            m.mask = m.mask.rolled(512);
            m
        })
        .collect();
    let merged = merge_seam(direct, rolled, 1024, 0.7);
    merged.iter().map(|m| rle::encode(&m.mask.mask).len()).sum::<usize>()
}

fn bench(c: &mut Criterion) {
    let img = Rgb8::filled(1024, 512, [100; 3]);
    let mut pred = canned(64);
    let p = params();
    let old = params_9fbff94();
    let mut g = c.benchmark_group("sam3_postprocess_1024x512");
    g.sample_size(10);
    // The old path's output, converted to today's type for the shared seam merge.
    let old_pass = |pred: &mut Canned, img: &Rgb8| -> Vec<GeneratedMask> {
        amg_9fbff94::generate(pred, img, &old)
            .unwrap_or_default()
            .into_iter()
            .map(|m| GeneratedMask {
                mask: m.mask,
                predicted_iou: m.predicted_iou,
                stability_score: m.stability_score,
                point: m.point,
                crop_box: m.crop_box,
            })
            .collect()
    };
    g.bench_function("before_9fbff94/amg_32x32_one_pass", |b| {
        b.iter(|| black_box(old_pass(&mut pred, &img).len()))
    });
    g.bench_function("after/amg_32x32_one_pass", |b| {
        b.iter(|| black_box(generate(&mut pred, &img, &p).map(|m| m.len())))
    });
    g.bench_function("before_9fbff94/amg_32x32_two_passes_seam_merge_rle", |b| {
        b.iter(|| black_box(two_passes(&img, |im| old_pass(&mut pred, im))))
    });
    g.bench_function("after/amg_32x32_two_passes_seam_merge_rle", |b| {
        b.iter(|| black_box(two_passes(&img, |im| generate(&mut pred, im, &p).unwrap_or_default())))
    });
    g.finish();
    // What each path keeps, for the record (the canned logits are the same for both).
    let (a, b) =
        (old_pass(&mut pred, &img).len(), generate(&mut pred, &img, &p).map_or(0, |m| m.len()));
    eprintln!("masks kept in one pass: before_9fbff94 {a}, after {b}");
}

criterion_group!(benches, bench);
criterion_main!(benches);
