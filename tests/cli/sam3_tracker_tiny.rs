//! The `sam3` stage on the real SAM3 tracker architecture: a tiny random transformers
//! `Sam3TrackerModel` exported in the onnx-community split by
//! tools/export/sam3_tracker_tiny.py (exact, flawed and gain decoders). `make test-models`
//! builds the graphs and runs these with `--run-ignored only`; in `make test` they report
//! skipped (ignored), as the graphs and torch are not there.

use std::path::{Path, PathBuf};

use crate::util::*;

/// The graphs' folder (`CURATE_SAM3_TINY`, set by `make test-models`).
fn tiny() -> PathBuf {
    let dir = std::env::var_os("CURATE_SAM3_TINY")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".cache/models/sam3_tracker_tiny"));
    assert!(
        dir.join("manifest.json").is_file(),
        "{} holds no tiny SAM3 tracker export; run `make test-models`",
        dir.display()
    );
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn inspect(file: &Path) -> std::process::Output {
    let cfg = root().join("configs/fixtures.toml");
    run(curate().args(["models", "inspect", s(file), "--config", s(&cfg)]))
}

/// The fixture scenes with `scene_0000/pano_00` as a PNG (lossless, so the reference reads
/// the pixels the stage reads, whatever its JPEG decoder).
fn png_input(t: &Path) -> PathBuf {
    let input = t.join("input");
    copy_dir(&root().join("fixtures/synth"), &input);
    let pano = input.join("scene_0000/pano_00");
    rgb(&pano.join("rgb.jpg")).save(pano.join("rgb.png")).unwrap();
    std::fs::remove_file(pano.join("rgb.jpg")).unwrap();
    input
}

/// `--only sam3` on one fixture panorama with the pair in `variant`, a coarse grid and no
/// hole filling (the reference does none).
fn run_stage(input: &Path, w: &Path, variant: &str) -> std::process::Output {
    run_stage_with(input, w, variant, &[])
}

/// [`run_stage`] with further `--set`s.
fn run_stage_with(input: &Path, w: &Path, variant: &str, sets: &[&str]) -> std::process::Output {
    let dir = tiny().join(variant);
    let cfg = root().join("configs/fixtures.toml");
    let enc = format!("sam3.encoder={}", dir.join("vision_encoder.onnx").display());
    let dec = format!("sam3.decoder={}", dir.join("prompt_encoder_mask_decoder.onnx").display());
    run(curate()
        .args([
            "run",
            "--input",
            s(input),
            "--out",
            s(w),
            "--config",
            s(&cfg),
            "--filter",
            "synth/scene_0000/pano_00",
            "--only",
            "sam3",
            "--set",
            &enc,
            "--set",
            &dec,
            "--set",
            "sam3.points_per_side=8",
            "--set",
            "sam3.points_per_side_y=4",
            "--set",
            "sam3.max_hole_area=0",
        ])
        .args(sets.iter().flat_map(|kv| ["--set", kv])))
}

#[test]
#[ignore = "needs the tiny SAM3 tracker graphs and torch: make test-models"]
fn sam3_tracker_tiny_inspect_refuses_the_flawed_decoder_and_accepts_the_exact_one() {
    let dir = tiny();
    let o = inspect(&dir.join("exact/prompt_encoder_mask_decoder.onnx"));
    let out = text(&o.stdout);
    assert_eq!(code(&o), 0, "{out}{}", text(&o.stderr));
    assert!(out.contains("fits: SAM3 prompt encoder/mask decoder"), "{out}");
    assert!(out.contains("repeatability probe passed"), "{out}");
    assert!(out.contains("image_embeddings.2 [1, 256, 72, 72]"), "{out}");

    let o = inspect(&dir.join("flawed/prompt_encoder_mask_decoder.onnx"));
    let out = text(&o.stdout);
    assert_eq!(code(&o), 1, "{out}");
    assert!(out.contains("repeatability probe failed"), "{out}");
    assert!(out.contains("empty-box flaw"), "{out}");
    assert!(out.contains("[B,P,-1,C]"), "{out}");

    // The encoder: the exporter folded the no-memory add into the last conv's bias (the
    // export script checks the outputs equal HF's, embedding included), so the graph
    // cannot tell, and inspect says so rather than guessing.
    let o = inspect(&dir.join("vision_encoder.onnx"));
    let out = text(&o.stdout);
    assert_eq!(code(&o), 0, "{out}");
    assert!(out.contains("fits: SAM3 vision encoder"), "{out}");
    assert!(
        out.contains("no-memory embedding in image_embeddings.2: cannot be told (it comes from a `Conv` with a bias"),
        "{out}"
    );
}

#[test]
#[ignore = "needs the tiny SAM3 tracker graphs and torch: make test-models"]
fn sam3_tracker_tiny_stage_refuses_the_flawed_decoder_before_any_work() {
    let t = tmp();
    let w = t.path().join("W");
    let o = run_stage(&png_input(t.path()), &w, "flawed");
    let err = text(&o.stderr);
    assert_ne!(code(&o), 0, "{err}");
    assert!(err.contains("repeatability probe failed"), "{err}");
    assert!(err.contains("empty-box flaw"), "{err}");
    assert!(err.contains("prompt_encoder_mask_decoder.onnx"), "{err}");
    assert!(!w.join("work/synth/scene_0000/pano_00/sam3/masks.json").exists());
}

#[test]
#[ignore = "needs the tiny SAM3 tracker graphs and torch: make test-models"]
fn sam3_tracker_tiny_masks_repeat_and_match_the_transformers_model() {
    let t = tmp();
    let (w1, w2) = (t.path().join("A"), t.path().join("B"));
    let input = png_input(t.path());
    for w in [&w1, &w2] {
        let o = run_stage(&input, w, "gain");
        assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    }
    let rel = "work/synth/scene_0000/pano_00/sam3/masks.json";
    let (a, b) = (std::fs::read(w1.join(rel)).unwrap(), std::fs::read(w2.join(rel)).unwrap());
    assert_eq!(a, b, "masks differ between two runs");
    let masks: Vec<serde_json::Value> = serde_json::from_slice(&a).unwrap();
    assert!(
        !masks.is_empty(),
        "{} masks: the gain variant should pass the thresholds",
        masks.len()
    );

    let png = input.join("scene_0000/pano_00/rgb.png");
    let reference = transformers_masks(&png, &w1.join(rel), 4);
    // Random masks are large noisy regions: box NMS leaves few (1 with this grid).
    assert!(!reference.is_empty(), "{reference:?}");
    for r in &reference {
        assert_eq!(r["fragile"], 0, "pixels at the threshold: the comparison would be luck {r}");
    }
    same_masks(&masks, &reference);

    // Box NMS leaves one mask of random ones; without it (box_nms_thresh = 1: no IoU is
    // above it) every prompt's mask is kept, and several are compared.
    let w3 = t.path().join("C");
    let o = run_stage_with(&input, &w3, "gain", &["sam3.box_nms_thresh=1.0"]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let masks: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(w3.join(rel)).unwrap()).unwrap();
    let reference = transformers_masks(&png, &w3.join(rel), 8);
    // A mask with pixels at the threshold is left out (float noise decides them), not passed.
    let solid: Vec<serde_json::Value> =
        reference.iter().filter(|r| r["fragile"] == 0).cloned().collect();
    assert!(
        solid.len() >= 3,
        "{} of {} masks comparable: {reference:?}",
        solid.len(),
        reference.len()
    );
    same_masks(&masks, &solid);
}

/// What transformers' model gives for the prompts of up to `limit` records of `masks_json`
/// (tools/export/sam3_tracker_reference.py, with the gain variant's output gain).
fn transformers_masks(png: &Path, masks_json: &Path, limit: usize) -> Vec<serde_json::Value> {
    let dir = tiny();
    let manifest = json(&dir.join("manifest.json"));
    let o = run(std::process::Command::new(reference_python())
        .arg(root().join("tools/export/sam3_tracker_reference.py"))
        .args(["--model", s(&dir.join("hf"))])
        .args(["--image", s(png)])
        .args(["--masks", s(masks_json)])
        .args(["--mask-gain", &manifest["mask_gain"].to_string()])
        .args(["--iou-power", &manifest["iou_power"].to_string()])
        .args(["--limit", &limit.to_string()]));
    assert!(o.status.success(), "{}", text(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Each reference mask equals the stage's record of the same id: RLE, area, predicted IoU.
fn same_masks(masks: &[serde_json::Value], reference: &[serde_json::Value]) {
    for r in reference {
        let m = masks.iter().find(|m| m["id"] == r["id"]).unwrap();
        let iou = m["predicted_iou"].as_f64().unwrap();
        assert!((r["predicted_iou"].as_f64().unwrap() - iou).abs() < 1e-5, "{r} vs {iou}");
        assert_eq!(
            m["segmentation"]["counts"], r["counts"],
            "mask {} differs from transformers'",
            r["id"]
        );
        assert_eq!(m["area"], r["area"]);
    }
}

fn reference_python() -> PathBuf {
    std::env::var_os("CURATE_MODELS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv-torch/bin/python"))
}
