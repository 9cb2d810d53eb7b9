//! ONNX Runtime call time of the fixture SAM3 decoder and PanSt3R graphs through `ort`
//! (what the stages do per call), on deterministic synthetic inputs that
//! `benches/ort_python.py` builds identically for Python `onnxruntime`. Run both with
//! `curate/benches/compare_ort.sh`.

use criterion::{Criterion, criterion_group, criterion_main};
use curate::api::RuntimeConfig;
use curate::api::{Input, load};
use std::hint::black_box;
use std::path::PathBuf;

/// The same formula as ort_python.py: a smooth, deterministic pattern in [-1, 1].
fn pattern(n: usize, phase: f32) -> Vec<f32> {
    (0..n).map(|i| ((i as f32) * 0.001 + phase).sin()).collect()
}

fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/models")).join(rel)
}

fn bench(c: &mut Criterion) {
    let rt = RuntimeConfig::default();
    let decoder =
        match load(&rt, "SAM3 decoder", &fixture("sam3/prompt_encoder_mask_decoder.onnx"), "") {
            Ok(m) => m,
            Err(e) => {
                eprintln!("skipping: {e}");
                return;
            }
        };
    let panst3r = load(&rt, "PanSt3R", &fixture("panst3r/panst3r.onnx"), "")
        .unwrap_or_else(|e| panic!("{e}"));
    let emb0 = pattern(32 * 288 * 288, 0.0);
    let emb1 = pattern(64 * 144 * 144, 0.5);
    let emb2 = pattern(256 * 72 * 72, 1.0);
    let p = 64;
    let points: Vec<f32> = (0..p)
        .flat_map(|i| [((i % 8) as f32 + 0.5) * 126.0, ((i / 8) as f32 + 0.5) * 126.0, 0.0, 0.0])
        .collect();
    let labels: Vec<i64> = (0..p).flat_map(|_| [1, -1]).collect();
    let mut g = c.benchmark_group("ort_call");
    g.sample_size(20);
    g.bench_function("sam3_decoder_64_prompts", |b| {
        b.iter(|| {
            let inputs = vec![
                ("input_points", Input::F32(vec![1, p, 2, 2], points.clone())),
                ("input_labels", Input::I64(vec![1, p, 2], labels.clone())),
                ("input_boxes", Input::F32(vec![1, 0, 4], Vec::new())),
                ("image_embeddings.0", Input::F32Ref(vec![1, 32, 288, 288], &emb0)),
                ("image_embeddings.1", Input::F32Ref(vec![1, 64, 144, 144], &emb1)),
                ("image_embeddings.2", Input::F32Ref(vec![1, 256, 72, 72], &emb2)),
            ];
            let outs = ["iou_scores", "pred_masks", "object_score_logits"];
            black_box(decoder.run_with(inputs, &outs, |o| o[1].1.len()).unwrap_or(0))
        })
    });
    let images = pattern(15 * 3 * 192 * 256, 0.25);
    let emb = pattern(100 * 768, 2.0);
    g.bench_function("panst3r_15_views", |b| {
        b.iter(|| {
            let inputs = vec![
                ("images", Input::F32Ref(vec![1, 15, 3, 192, 256], &images)),
                ("class_emb", Input::F32Ref(vec![100, 768], &emb)),
            ];
            let outs = ["pred_logits", "pred_masks"];
            black_box(panst3r.run_with(inputs, &outs, |o| o[1].1.len()).unwrap_or(0))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
