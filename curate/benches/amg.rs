//! CPU milliseconds per panorama of the SAM mask-generator post-processing, model time
//! excluded: a 32×32 grid (1024 prompts, 16 batches of 64, three masks each) on a 1024×512
//! panorama, with both seam passes, then RLE encoding of the kept masks.
//!
//! The predictor hands out precomputed 288² logits (discs and wide bands of varied sizes,
//! like a room's objects and walls), so only the generator's own work is timed: stability,
//! boxes, NMS, upsampling of survivors, seam merge and COCO RLE.

use criterion::{Criterion, criterion_group, criterion_main};
use curate::masks::rle;
use curate::stages::sam3::amg::{AmgParams, Prediction, Predictor, generate};
use curate::stages::sam3::{merge_seam, roll_left};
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
        object_score_thresh: 0.0,
    }
}

fn bench(c: &mut Criterion) {
    let img = Rgb8::filled(1024, 512, [100; 3]);
    let mut pred = canned(64);
    let p = params();
    let mut g = c.benchmark_group("sam3_postprocess_1024x512");
    g.sample_size(10);
    g.bench_function("amg_32x32_one_pass", |b| {
        b.iter(|| black_box(generate(&mut pred, &img, &p).map(|m| m.len())))
    });
    g.bench_function("amg_32x32_two_passes_seam_merge_rle", |b| {
        b.iter(|| {
            let direct = generate(&mut pred, &img, &p).unwrap_or_default();
            let rolled_img = roll_left(&img, 512);
            let rolled: Vec<_> = generate(&mut pred, &rolled_img, &p)
                .unwrap_or_default()
                .into_iter()
                .map(|mut m| {
                    m.mask = m.mask.rolled(512);
                    m
                })
                .collect();
            let merged = merge_seam(direct, rolled, 1024, 0.7);
            black_box(merged.iter().map(|m| rle::encode(&m.mask.mask).len()).sum::<usize>())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
