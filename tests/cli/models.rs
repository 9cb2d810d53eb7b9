//! Model stages through ONNX Runtime on the fixture graphs: artifacts, COCO RLE against
//! pycocotools, the panorama seam, and refusals before any work.

use std::path::{Path, PathBuf};

use crate::util::*;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn fixtures_config() -> PathBuf {
    root().join("configs/fixtures.toml")
}

/// Runs project, sam3 and panst3r on one fixture scene.
fn run_models(w: &Path, filter: &str, extra: &[&str]) -> std::process::Output {
    let cfg = fixtures_config();
    let input = root().join("fixtures/synth");
    let mut args = vec![
        "run",
        "--input",
        s(&input),
        "--out",
        s(w),
        "--config",
        s(&cfg),
        "--filter",
        filter,
        // The verifier has its own tests (verify.rs) with their own test server.
        "--set",
        "verify.enabled=false",
    ];
    args.extend_from_slice(extra);
    run(curate().args(&args))
}

#[test]
fn model_stages_run_through_onnx_runtime_and_masks_decode_with_pycocotools() {
    let t = tmp();
    let w = t.path().join("W");
    let o = run_models(&w, "synth/scene_0000/*", &["--only", "sam3"]);
    assert_eq!(code(&o), 0);
    let o = run_models(&w, "synth/scene_0000/*", &[]);
    assert_eq!(code(&o), 0);
    let item = w.join("work/synth/scene_0000/pano_00");
    for stage in ["project", "sam3", "panst3r"] {
        assert_eq!(json(&item.join(format!("{stage}/stage.json")))["status"], "done", "{stage}");
    }
    let rec = json(&item.join("sam3/stage.json"));
    assert!(
        rec["inputs"]["file:sam3.encoder"].is_string()
            && rec["inputs"]["file:sam3.decoder"].is_string()
    );
    let masks = json(&item.join("sam3/masks.json"));
    let masks = masks.as_array().unwrap();
    assert!(masks.len() >= 8, "{} masks", masks.len());
    for (i, m) in masks.iter().enumerate() {
        assert_eq!(m["id"], i);
        assert_eq!(m["segmentation"]["size"], serde_json::json!([512, 1024]));
        let iou = m["predicted_iou"].as_f64().unwrap();
        assert!(iou > 0.8, "kept only above pred_iou_thresh: {iou}");
        assert!(m["stability_score"].as_f64().unwrap() >= 0.95);
    }
    // Every mask of both panoramas decodes with pycocotools to the same pixels: area and
    // bbox agree, and pycocotools re-encodes it to the identical string.
    let files: Vec<PathBuf> = ["pano_00", "pano_01"]
        .iter()
        .map(|p| w.join(format!("work/synth/scene_0000/{p}/sam3/masks.json")))
        .collect();
    let o = run(python().arg(root().join("tools/reference/check_masks.py")).args(&files));
    assert!(o.status.success(), "{}", text(&o.stdout));
    // PanSt3R regions: label maps hold vocabulary ids or 255, and the stand-in's confused
    // class shows up (cabinets labelled refrigerator).
    let regions = json(&item.join("panst3r/regions.json"));
    assert_eq!(regions["mode"], "class");
    assert_eq!(regions["crops"].as_array().unwrap().len(), 15);
    let mut classes = std::collections::BTreeSet::new();
    for c in regions["crops"].as_array().unwrap() {
        for r in c["regions"].as_array().unwrap() {
            classes.insert(r["class"].as_str().unwrap().to_string());
        }
    }
    assert!(
        classes.contains("wall") && classes.contains("floor") && classes.contains("refrigerator"),
        "{classes:?}"
    );
    assert!(!classes.contains("cabinet"));
    let img = image::open(item.join("panst3r/regions/07.png")).unwrap().into_luma8();
    assert_eq!(img.dimensions(), (256, 192));
    assert!(img.as_raw().iter().all(|&v| v < 100 || v == 255));
    // The junk queries of the stand-in stay below the score threshold.
    let q = regions["queries"].as_array().unwrap();
    assert!(q.iter().any(|q| q["kept"] == false));
}

/// The instance id of the sofa crossing the seam in scene_0000/pano_00, and masks.json.
fn seam_masks(w: &Path, extra: &[&str]) -> (Vec<serde_json::Value>, image::GrayImage) {
    let o = run_models(w, "synth/scene_0000/pano_00", &[&["--only", "sam3"], extra].concat());
    assert_eq!(code(&o), 0);
    let masks =
        json(&w.join("work/synth/scene_0000/pano_00/sam3/masks.json")).as_array().unwrap().clone();
    let sem = image::open(fixture("synth/scene_0000/pano_00/semantic.png")).unwrap().into_luma8();
    (masks, sem)
}

fn mask_at(masks: &[serde_json::Value], x: u32, y: u32, w: u32, h: u32) -> Option<u64> {
    // COCO RLE is column-major: walk the runs to the pixel.
    let target = x as u64 * h as u64 + y as u64;
    let mut hit = None;
    for m in masks {
        let counts = decode_counts(m["segmentation"]["counts"].as_str().unwrap());
        let mut pos = 0u64;
        for (i, c) in counts.iter().enumerate() {
            if target < pos + c {
                if i % 2 == 1 {
                    // Smallest mask wins, as in composition (masks.json is largest first).
                    hit = Some(m["id"].as_u64().unwrap());
                }
                break;
            }
            pos += c;
        }
    }
    let _ = w;
    hit
}

fn decode_counts(s: &str) -> Vec<u64> {
    let b = s.as_bytes();
    let mut out: Vec<i64> = Vec::new();
    let mut p = 0;
    while p < b.len() {
        let (mut x, mut k, mut more) = (0i64, 0, true);
        while more {
            let c = b[p] as i64 - 48;
            x |= (c & 0x1f) << (5 * k);
            more = c & 0x20 != 0;
            p += 1;
            k += 1;
            if !more && c & 0x10 != 0 {
                x |= -1i64 << (5 * k);
            }
        }
        if out.len() > 2 {
            x += out[out.len() - 2];
        }
        out.push(x);
    }
    out.into_iter().map(|v| v as u64).collect()
}

#[test]
fn an_object_across_the_erp_seam_comes_out_as_one_mask() {
    let t = tmp();
    let (masks, sem) = seam_masks(&t.path().join("W"), &[]);
    let sofa = 23u8;
    let (w, h) = sem.dimensions();
    let rows: Vec<u32> = (0..h)
        .filter(|&y| sem.get_pixel(0, y)[0] == sofa && sem.get_pixel(w - 1, y)[0] == sofa)
        .collect();
    assert!(rows.len() > 10, "the fixture's sofa straddles the seam");
    let y = rows[rows.len() / 2];
    let left = mask_at(&masks, 2, y, w, h);
    let right = mask_at(&masks, w - 3, y, w, h);
    assert!(left.is_some() && left == right, "left {left:?} right {right:?}");
    let m = &masks[left.unwrap() as usize];
    assert_eq!(m["seam"], true);
    assert_eq!(m["bbox"][2], w, "a seam mask spans the full width in unrolled coordinates");

    // Without seam handling the same sofa is two masks: the handling is what makes it one.
    let t2 = tmp();
    let (masks, _) = seam_masks(&t2.path().join("W"), &["--set", "sam3.seam=none"]);
    let (left, right) = (mask_at(&masks, 2, y, w, h), mask_at(&masks, w - 3, y, w, h));
    assert!(left.is_some() && right.is_some() && left != right, "left {left:?} right {right:?}");
}

#[test]
fn changing_the_projection_reruns_project_and_panst3r_but_not_sam3() {
    let t = tmp();
    let w = t.path().join("W");
    assert_eq!(code(&run_models(&w, "synth/scene_0000/pano_00", &[])), 0);
    let sam = w.join("work/synth/scene_0000/pano_00/sam3/masks.json");
    let before = std::fs::metadata(&sam).unwrap().modified().unwrap();
    let o = run_models(&w, "synth/scene_0000/pano_00", &["--set", "projection.overlap_h=82"]);
    assert_eq!(code(&o), 0);
    let err = text(&o.stderr);
    assert!(err.contains("project  ran     1") && err.contains("panst3r  ran     1"), "{err}");
    assert!(err.contains("sam3     ran     0  fresh     1"), "{err}");
    assert_eq!(std::fs::metadata(&sam).unwrap().modified().unwrap(), before);
}

#[test]
fn the_baked_panst3r_graph_runs_without_class_embeddings() {
    let t = tmp();
    let w = t.path().join("W");
    let baked = fixture("models/panst3r/panst3r_baked.onnx");
    let model = format!("panst3r.model={}", s(&baked));
    let o = run_models(&w, "synth/scene_0000/pano_00", &["--only", "project"]);
    assert_eq!(code(&o), 0);
    let o = run_models(
        &w,
        "synth/scene_0000/pano_00",
        &["--only", "panst3r", "--set", &model, "--set", "panst3r.class_embeddings=\"\""],
    );
    assert_eq!(code(&o), 0);
    let regions = json(&w.join("work/synth/scene_0000/pano_00/panst3r/regions.json"));
    assert!(regions["crops"][0]["regions"].as_array().unwrap().len() >= 2);
    // Embeddings given to a graph that has them baked in: refused, naming the key.
    let o = run_models(&w, "synth/scene_0000/pano_00", &["--only", "panst3r", "--set", &model]);
    assert_eq!(code(&o), 1);
    assert!(
        text(&o.stderr).contains("no class_emb input")
            && text(&o.stderr).contains("panst3r.class_embeddings"),
        "{}",
        text(&o.stderr)
    );
    // A graph that needs embeddings without them: refused, saying what to set.
    let o = run_models(
        &w,
        "synth/scene_0000/pano_00",
        &["--only", "panst3r", "--set", "panst3r.class_embeddings=\"\""],
    );
    assert_eq!(code(&o), 1);
    assert!(text(&o.stderr).contains("set panst3r.class_embeddings"), "{}", text(&o.stderr));
}

#[test]
fn missing_models_wrong_graphs_and_missing_runtime_stop_before_any_work() {
    let t = tmp();
    let input = s(&root().join("fixtures/synth")).to_string();
    let cfg = s(&fixtures_config()).to_string();
    let check = |extra: &[&str], env: Option<(&str, &str)>, want_code: i32, needles: &[&str]| {
        let w = t.path().join(format!("W{}", rand_suffix()));
        let mut c = curate();
        c.args(["run", "--input", &input, "--out", s(&w), "--config", &cfg]).args(extra);
        if let Some((k, v)) = env {
            c.env(k, v);
        }
        let o = run(&mut c);
        assert_eq!(code(&o), want_code, "{extra:?}");
        let err = text(&o.stderr);
        for n in needles {
            assert!(err.contains(n), "{n:?} not in {err}");
        }
        assert!(!w.join("work").exists(), "nothing ran");
    };
    // The default paths of the paper config: models are not in the repository.
    check(
        &["--set", "sam3.encoder=/nonexistent/vision_encoder.onnx"],
        None,
        2,
        &[
            "SAM3 vision encoder model not found",
            "/nonexistent/vision_encoder.onnx",
            "sam3-tracker-ONNX",
            "docs/models.md",
        ],
    );
    check(
        &["--set", "panst3r.model=/nonexistent/panst3r.onnx"],
        None,
        2,
        &["PanSt3R model not found", "tools/export/panst3r_to_onnx.py"],
    );
    // A graph with the wrong interface: the PanSt3R graph given as the SAM3 encoder.
    let wrong = format!("sam3.encoder={}", s(&fixture("models/panst3r/panst3r.onnx")));
    check(
        &["--set", &wrong],
        None,
        1,
        &[
            "does not fit the expected interface",
            "missing input `pixel_values f32[?,3,?,?]`",
            "The graph has inputs [images f32[1,?,3,?,?]",
        ],
    );
    // No ONNX Runtime where the environment says it is.
    check(
        &[],
        Some(("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")),
        2,
        &[
            "ORT_DYLIB_PATH points at /nonexistent/libonnxruntime.so",
            "pip install onnxruntime==1.31.1",
        ],
    );
    // A file that is not a library at all.
    let notlib = t.path().join("libonnxruntime.so");
    std::fs::write(&notlib, b"not a library").unwrap();
    check(
        &[],
        Some(("ORT_DYLIB_PATH", s(&notlib))),
        2,
        &["loading ONNX Runtime from", "pip install onnxruntime"],
    );
}

fn rand_suffix() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    N.fetch_add(1, Ordering::SeqCst)
}

#[test]
fn kill_9_during_the_model_stages_then_rerun_gives_byte_identical_artifacts() {
    let t = tmp();
    let clean = t.path().join("clean");
    assert_eq!(code(&run_models(&clean, "synth/scene_0000/*", &[])), 0);
    let w = t.path().join("W");
    let cfg = fixtures_config();
    let input = root().join("fixtures/synth");
    let mut child = curate()
        .args([
            "run",
            "--input",
            s(&input),
            "--out",
            s(&w),
            "--config",
            s(&cfg),
            "--filter",
            "synth/scene_0000/*",
            "--jobs",
            "1",
            "--quiet",
            "--set",
            "verify.enabled=false",
        ])
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    // Kill once the first panorama's masks are on disk: the run is inside the model stages.
    while !w.join("work/synth/scene_0000/pano_00/sam3/stage.json").exists()
        && started.elapsed().as_secs() < 120
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    assert!(!child.wait().unwrap().success());
    assert!(
        !w.join("work/synth/scene_0000/pano_01/panst3r/stage.json").exists(),
        "killed before the end"
    );
    let o = run_models(&w, "synth/scene_0000/*", &[]);
    assert_eq!(code(&o), 0);
    let (a, b) = (artifacts(&clean), artifacts(&w));
    let only_a: Vec<_> = a.keys().filter(|k| !b.contains_key(*k)).collect();
    let only_b: Vec<_> = b.keys().filter(|k| !a.contains_key(*k)).collect();
    assert!(only_a.is_empty() && only_b.is_empty(), "{only_a:?} / {only_b:?}");
    for (k, v) in &a {
        assert!(b[k] == *v, "{k} differs after resume");
    }
}

/// `masks.json` of `sam3` on one panorama with the given extra settings.
fn sam3_masks(w: &Path, extra: &[&str]) -> Vec<u8> {
    let o = run_models(w, "synth/scene_0000/pano_00", &[&["--only", "sam3"], extra].concat());
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    std::fs::read(w.join("work/synth/scene_0000/pano_00/sam3/masks.json")).unwrap()
}

#[test]
fn the_graph_variants_give_masks_identical_to_the_standard_fixtures() {
    let t = tmp();
    let standard = sam3_masks(&t.path().join("standard"), &[]);
    assert!(standard.len() > 1000, "some masks");
    // The encoder declares its outputs as .2, image_hw (int64), .0, .1: bound by name, the
    // extra output never read.
    let reordered = fixture("models/sam3_variants/vision_encoder_reordered.onnx");
    let enc = format!("sam3.encoder={}", s(&reordered));
    assert!(standard == sam3_masks(&t.path().join("reordered"), &["--set", &enc]));
    // The decoder takes exactly 16 prompts per call: batches of 40 split into 16 + 16 + 8
    // (padded), and the grid's last batch (288 = 7 · 40 + 8) is one padded call.
    let p16 = fixture("models/sam3_variants/prompt_encoder_mask_decoder_p16.onnx");
    let dec = format!("sam3.decoder={}", s(&p16));
    let w = t.path().join("p16");
    let masks = sam3_masks(&w, &["--set", &dec, "--set", "sam3.points_per_batch=40"]);
    assert!(standard == masks, "fixed prompt axis: same masks");
    let rec = json(&w.join("work/synth/scene_0000/pano_00/sam3/stage.json"));
    assert!(rec["inputs"]["file:sam3.decoder"].is_string());
}

fn inspect(file: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["models", "inspect", s(file)];
    args.extend_from_slice(extra);
    curate_out(&args)
}

#[test]
fn models_inspect_names_the_contract_each_fixture_graph_fits() {
    let cases: [(&str, &str, &[&str]); 6] = [
        (
            "sam3/vision_encoder.onnx",
            "SAM3 vision encoder",
            &[
                "pixel_values",
                "f32  [1, 3, 1008, 1008]",
                "input images 1008×1008",
                // The stand-in has no no-memory embedding, and inspect reads that off the graph.
                "image_embeddings.2 comes straight from a `Concat` with no constant added",
            ],
        ),
        (
            "sam3/prompt_encoder_mask_decoder.onnx",
            "SAM3 prompt encoder/mask decoder",
            &[
                "input_labels",
                "i64  [1, num_points, points_per_prompt]",
                "prompt axis dynamic ([1, num_points, points_per_prompt, 2])",
                "mask logits [1, num_points, 3, 288, 288]",
                "repeatability probe passed with encoder",
                "image_embeddings.0 [1, 32, 288, 288]",
            ],
        ),
        (
            "sam3_variants/vision_encoder_reordered.onnx",
            "SAM3 vision encoder",
            &["image_hw", "i64  [2]", "outputs not read (ignored): image_hw"],
        ),
        (
            "sam3_variants/prompt_encoder_mask_decoder_p16.onnx",
            "SAM3 prompt encoder/mask decoder",
            &[
                "f32  [1, 16, points_per_prompt, 2]",
                "prompt axis fixed at 16",
                // No encoder beside it, none configured (the default config's is absent).
                "repeatability probe not run: no vision_encoder.onnx beside it",
            ],
        ),
        (
            "panst3r/panst3r.onnx",
            "PanSt3R",
            &[
                "f32  [1, views, 3, height, width]",
                "takes class embeddings",
                "takes the 256×192 crops as they are",
            ],
        ),
        ("panst3r/panst3r_baked.onnx", "PanSt3R", &["class embeddings baked in"]),
    ];
    for (file, contract, needles) in cases {
        let o = inspect(&fixture(&format!("models/{file}")), &[]);
        assert_eq!(code(&o), 0, "{file}: {}", text(&o.stderr));
        let stdout = text(&o.stdout);
        assert!(stdout.contains(&format!("fits: {contract}\n")), "{file}: {stdout}");
        assert_eq!(stdout.matches("fits: ").count(), 1, "{file} fits one contract: {stdout}");
        for n in needles {
            assert!(stdout.contains(n), "{file}: {n:?} not in {stdout}");
        }
        let o = inspect(&fixture(&format!("models/{file}")), &["--json"]);
        assert_eq!(code(&o), 0);
        let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(r["fits"], serde_json::json!([contract]), "{file}");
        assert!(r["closest"].is_null());
        assert!(r["runtime"].as_str().unwrap().starts_with("ORT Build Info"), "{r}");
        assert!(
            r["runtime_library"].as_str().unwrap().ends_with("libonnxruntime.so.1.31.1"),
            "{r}"
        );
        let trials = r["contracts"].as_array().unwrap();
        assert_eq!(trials.len(), 3);
        for t in trials {
            assert_eq!(t["fits"] == true, t["contract"] == contract, "{file}: {t}");
            assert_eq!(t["fits"] == true, t["problems"].as_array().unwrap().is_empty(), "{t}");
        }
    }
    // Shapes are the session's: the symbolic dimensions keep their names in JSON too.
    let o =
        inspect(&fixture("models/sam3_variants/prompt_encoder_mask_decoder_p16.onnx"), &["--json"]);
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["inputs"][0]["name"], "input_points");
    assert_eq!(r["inputs"][0]["shape"], serde_json::json!([1, 16, -1, 2]));
    assert_eq!(r["inputs"][0]["dims"], "[1, 16, points_per_prompt, 2]");
}

#[test]
fn models_inspect_says_what_is_wrong_with_a_graph_that_fits_nothing() {
    let wrong = fixture("models/sam3_variants/prompt_encoder_mask_decoder_wrong.onnx");
    let o = inspect(&wrong, &[]);
    assert_eq!(code(&o), 1, "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    for n in [
        "fits no contract curate knows; closest: SAM3 prompt encoder/mask decoder",
        "input expected `input_labels i64[?,?,?]`, found `input_labels f32[1,?,?]`",
        "output expected `pred_masks f32[?,?,3,?,?]`, found `pred_masks f32[1,1,288,288]`",
        "missing output `object_score_logits f32[?,?,1]`",
        "does not fit: SAM3 vision encoder (",
    ] {
        assert!(stdout.contains(n), "{n:?} not in {stdout}");
    }
    assert!(!stdout.contains("fits: "), "{stdout}");
    let o = inspect(&wrong, &["--json"]);
    assert_eq!(code(&o), 1);
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["fits"], serde_json::json!([]));
    assert_eq!(r["closest"], "SAM3 prompt encoder/mask decoder");
    // The same check as a run: the stage refuses this decoder with the same lines.
    let t = tmp();
    let dec = format!("sam3.decoder={}", s(&wrong));
    let o = run_models(
        &t.path().join("W"),
        "synth/scene_0000/pano_00",
        &["--only", "sam3", "--set", &dec],
    );
    assert_eq!(code(&o), 1);
    assert!(
        text(&o.stderr).contains("missing output `object_score_logits f32[?,?,1]`"),
        "{}",
        text(&o.stderr)
    );
    // Not a graph, and no file: ONNX Runtime's refusal and the run's messages.
    let o = inspect(&fixture("models/panst3r/class_emb.npy"), &[]);
    assert_eq!(code(&o), 2);
    assert!(text(&o.stderr).contains("loading ONNX model"), "{}", text(&o.stderr));
    let o = inspect(Path::new("/nonexistent/graph.onnx"), &[]);
    assert_eq!(code(&o), 2);
    assert!(text(&o.stderr).contains("ONNX model not found at /nonexistent/graph.onnx"));
    let o = curate()
        .args(["models", "inspect", s(&wrong)])
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .output()
        .unwrap();
    assert_eq!(code(&o), 2);
    assert!(text(&o.stderr).contains("ORT_DYLIB_PATH points at /nonexistent/libonnxruntime.so"));
}

#[test]
fn decoders_that_fail_the_repeatability_probe_are_refused_by_inspect_and_by_the_stage() {
    let t = tmp();
    let input = root().join("fixtures/synth");
    let cfg = fixtures_config();
    // Fresh random values on every call (as uninitialised memory gives), and a prompt whose
    // outputs depend on the other prompts of its call: right names and shapes, both refused.
    for (fault, says) in [
        (
            "noise",
            "the same 3 prompts gave different outputs before and after a call with 5 prompts",
        ),
        (
            "crosstalk",
            "one prompt gave different outputs alone (1 prompt(s), empty input_boxes) than inside a call of 3",
        ),
    ] {
        let file =
            fixture(&format!("models/sam3_variants/prompt_encoder_mask_decoder_{fault}.onnx"));
        let o = inspect(&file, &["--config", s(&cfg)]);
        let out = text(&o.stdout);
        assert_eq!(code(&o), 1, "{fault}: {out}");
        for n in ["repeatability probe failed", says, "empty-box flaw", "[B,P,-1,C]"] {
            assert!(out.contains(n), "{fault}: {n:?} not in {out}");
        }
        let w = t.path().join(format!("W-{fault}"));
        let dec = format!("sam3.decoder={}", s(&file));
        let o = run(curate().args([
            "run",
            "--input",
            s(&input),
            "--out",
            s(&w),
            "--config",
            s(&cfg),
            "--only",
            "sam3",
            "--set",
            &dec,
        ]));
        let err = text(&o.stderr);
        assert_eq!(code(&o), 1, "{fault}: {err}");
        for n in [
            "repeatability probe failed",
            says,
            &format!("prompt_encoder_mask_decoder_{fault}.onnx"),
        ] {
            assert!(err.contains(n), "{fault}: {n:?} not in {err}");
        }
        assert!(!w.join("work").exists(), "{fault}: nothing ran");
    }
    // The standard stand-in passes, with its encoder beside it.
    let o = inspect(&fixture("models/sam3/prompt_encoder_mask_decoder.onnx"), &[]);
    assert_eq!(code(&o), 0);
    assert!(text(&o.stdout).contains("repeatability probe passed"), "{}", text(&o.stdout));
    // A fixed prompt axis (16): every probe call has 16 prompts; with sam3.encoder from the
    // configuration, as nothing is beside it.
    let p16 = fixture("models/sam3_variants/prompt_encoder_mask_decoder_p16.onnx");
    let o = inspect(&p16, &["--config", s(&cfg)]);
    assert_eq!(code(&o), 0, "{}", text(&o.stdout));
    let out = text(&o.stdout);
    assert!(out.contains("repeatability probe passed with encoder"), "{out}");
    assert!(out.contains("fixtures/models/sam3/vision_encoder.onnx"), "{out}");
}
