//! Stage `match`, stage `export` and `curate eval`: the paper's metrics on the synthetic
//! fixtures, agreement with an independent numpy computation, rerun scope, label formats,
//! ground-truth adapters.

use std::path::Path;

use crate::util::*;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn pipeline(w: &Path, filter: &str, extra: &[&str]) -> std::process::Output {
    let cfg = root().join("configs/fixtures.toml");
    let input = root().join("fixtures/synth");
    let mut args: Vec<String> =
        // Verification has its own tests (verify.rs); here the matched map is exported.
        ["run", "--input", s(&input), "--out", s(w), "--config", s(&cfg), "--filter", filter, "--set", "verify.enabled=false"]
            .iter()
            .map(|a| a.to_string())
            .collect();
    args.extend(extra.iter().map(|a| a.to_string()));
    run(curate().args(&args))
}

fn eval_json(w: &Path, stage: &str) -> serde_json::Value {
    let o = curate_out(&[
        "eval",
        "--out",
        s(w),
        "--gt",
        s(&fixture("synth")),
        "--dataset",
        "synth",
        "--stage",
        stage,
        "--json",
    ]);
    assert_eq!(code(&o), 0);
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn sam_refinement_improves_miou_over_raw_panst3r_and_eval_agrees_with_numpy() {
    let t = tmp();
    let w = t.path().join("W");
    assert_eq!(code(&pipeline(&w, "synth/*", &[])), 0);
    let raw = eval_json(&w, "raw");
    let matched = eval_json(&w, "matched");
    for (stage, ours) in [("raw", &raw), ("matched", &matched)] {
        let o = run(python()
            .arg(root().join("tools/reference/eval_numpy.py"))
            .arg(&w)
            .arg(fixture("synth"))
            .arg(stage));
        assert!(o.status.success());
        let theirs: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(ours["images"], 6);
        assert_eq!(theirs["images"], 6);
        for k in ["miou", "macc"] {
            let (a, b) = (ours[k].as_f64().unwrap(), theirs[k].as_f64().unwrap());
            assert!((a - b).abs() < 1e-12, "{stage} {k}: curate {a} numpy {b}");
        }
        // Per class too: numpy keys are class ids, curate's are names.
        let names: Vec<String> =
            std::fs::read_to_string(root().join("configs/vocab/scannetpp_top100.txt"))
                .unwrap()
                .lines()
                .map(str::to_string)
                .collect();
        for (id, v) in theirs["per_class"].as_object().unwrap() {
            let name = &names[id.parse::<usize>().unwrap()];
            let c = &ours["per_class"][name];
            assert_eq!(c["gt_pixels"], v["gt_pixels"], "{name}");
            assert!(
                (c["iou"].as_f64().unwrap() - v["iou"].as_f64().unwrap()).abs() < 1e-12,
                "{stage} {name}"
            );
        }
    }
    let (r, m) = (raw["miou"].as_f64().unwrap(), matched["miou"].as_f64().unwrap());
    eprintln!("mIoU raw {r:.4} matched {m:.4}");
    assert!(m > r + 0.02, "SAM refinement improves mIoU over raw PanSt3R: {r} → {m}");
    // The deliberately confused class: cabinets come out as refrigerators, so cabinet IoU is 0.
    assert_eq!(matched["per_class"]["cabinet"]["iou"], 0.0);
    // The readable table prints both figures.
    let o = curate_out(&[
        "eval",
        "--out",
        s(&w),
        "--gt",
        s(&fixture("synth")),
        "--dataset",
        "synth",
        "--stage",
        "raw",
    ]);
    assert!(text(&o.stdout).contains("mIoU") && text(&o.stdout).contains("stage raw"));
}

#[test]
fn a_new_tau_reruns_match_and_export_only_and_labels_are_well_formed() {
    let t = tmp();
    let w = t.path().join("W");
    assert_eq!(code(&pipeline(&w, "synth/scene_0000/*", &[])), 0);
    let o = pipeline(&w, "synth/scene_0000/*", &["--set", "match.iou_threshold=0.6"]);
    assert_eq!(code(&o), 0);
    let err = text(&o.stderr);
    for (stage, ran) in
        [("project ", 0), ("sam3    ", 0), ("panst3r ", 0), ("match   ", 2), ("export  ", 2)]
    {
        assert!(err.contains(&format!("{stage} ran     {ran}")), "{stage}: {err}");
    }
    let m = json(&w.join("work/synth/scene_0000/pano_00/match/matches.json"));
    assert_eq!(m["iou_threshold"], 0.6);
    for mask in m["masks"].as_array().unwrap() {
        if mask["label"].is_null() {
            assert!(mask["best_iou"].as_f64().unwrap() <= 0.6);
        } else {
            assert!(mask["best_iou"].as_f64().unwrap() > 0.6);
        }
    }
    // Semantic labels: only 0..99 and 255, at the working size.
    for p in ["pano_00", "pano_01"] {
        let img =
            image::open(w.join(format!("labels/synth/scene_0000/{p}.png"))).unwrap().into_luma8();
        assert_eq!(img.dimensions(), (1024, 512));
        assert!(img.as_raw().iter().all(|&v| v < 100 || v == 255));
        assert!(img.as_raw().iter().filter(|&&v| v != 255).count() > 400_000);
    }
    let manifest = std::fs::read_to_string(w.join("labels/manifest.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> =
        manifest.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2, "a line for every image");
    assert_eq!(lines[0]["label"], "synth/scene_0000/pano_00.png");
    assert_eq!(lines[0]["label_source"], "matched");
    assert!(
        lines[0]["fingerprints"]["match"].is_string()
            && lines[0]["fingerprints"]["sam3"].is_string()
    );
    let classes = json(&w.join("labels/classes.json"));
    assert_eq!(classes.as_array().unwrap().len(), 100);
    assert_eq!(classes[0]["name"], "wall");
    // The example loader reads it the way a training Dataset would.
    let o = run(python().arg(root().join("examples/load_labels.py")).arg(w.join("labels")));
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["items"], 2);

    // Panoptic: R is the class, every kept mask its own instance; export alone reruns.
    let o = pipeline(
        &w,
        "synth/scene_0000/*",
        &[
            "--set",
            "match.iou_threshold=0.6",
            "--set",
            "export.format=panoptic",
            "--set",
            "export.color_preview=true",
        ],
    );
    assert_eq!(code(&o), 0);
    assert!(
        text(&o.stderr).contains("match    ran     0")
            && text(&o.stderr).contains("export   ran     2")
    );
    let pan = image::open(w.join("labels/synth/scene_0000/pano_00.png")).unwrap().into_rgb8();
    let sem_map = image::open(w.join("work/synth/scene_0000/pano_00/match/semantic_matched.png"))
        .unwrap()
        .into_luma8();
    let inst_map = image::open(w.join("work/synth/scene_0000/pano_00/match/instances_matched.png"))
        .unwrap()
        .into_luma16();
    let mut class_of_instance = std::collections::BTreeMap::new();
    for ((p, &c), &k) in pan.pixels().zip(sem_map.as_raw()).zip(inst_map.as_raw()) {
        let inst = p[1] as u16 | (p[2] as u16) << 8;
        if c == 255 {
            assert_eq!(p.0, [0, 0, 0], "unlabelled pixels are void");
            continue;
        }
        assert_eq!(p[0], c, "R is the class");
        assert_eq!(inst, k, "the instance is the kept mask");
        assert_eq!(*class_of_instance.entry(inst).or_insert(c), c, "one class per instance");
    }
    let labelled = m["masks"].as_array().unwrap().iter().filter(|x| !x["label"].is_null()).count();
    assert!(
        class_of_instance.len() <= labelled
            && class_of_instance.len() >= labelled.saturating_sub(2),
        "{} instances for {labelled} kept masks",
        class_of_instance.len()
    );
    assert!(w.join("labels-color/synth/scene_0000/pano_00.png").exists());
    // Switching the preview off removes it (no stale files in labels/).
    let o = pipeline(
        &w,
        "synth/scene_0000/*",
        &["--set", "match.iou_threshold=0.6", "--set", "export.format=panoptic"],
    );
    assert_eq!(code(&o), 0);
    assert!(!w.join("labels-color/synth/scene_0000/pano_00.png").exists());
}

#[test]
fn per_crop_affinity_component_regions_and_original_size_work() {
    let t = tmp();
    let w = t.path().join("W");
    let o = pipeline(
        &w,
        "synth/scene_0001/pano_00",
        &[
            "--set",
            "match.affinity=\"per-crop\"",
            "--set",
            "panst3r.regions=components",
            "--set",
            "export.original_size=true",
        ],
    );
    assert_eq!(code(&o), 0);
    let item = w.join("work/synth/scene_0001/pano_00");
    let m = json(&item.join("match/matches.json"));
    assert_eq!(m["affinity"], "per-crop");
    assert!(
        m["regions"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["members"].as_array().unwrap().len() == 1)
    );
    assert!(m["masks"].as_array().unwrap().iter().any(|x| !x["label"].is_null()));
    let regions = json(&item.join("panst3r/regions.json"));
    assert_eq!(regions["mode"], "components");
    assert!(item.join("panst3r/regions/00.ids.png").exists());
    let img = image::open(w.join("labels/synth/scene_0001/pano_00.png")).unwrap();
    assert_eq!(
        (img.width(), img.height()),
        (1024, 512),
        "the source is 1024×512, so original size is the same"
    );
}

#[test]
fn no_sam3_exports_the_raw_splatted_panst3r_map() {
    let t = tmp();
    let w = t.path().join("W");
    let o = pipeline(&w, "synth/scene_0000/pano_00", &["--no-sam3"]);
    assert_eq!(code(&o), 0);
    let item = w.join("work/synth/scene_0000/pano_00");
    assert!(!item.join("sam3").exists(), "SAM3 did not run");
    assert!(!item.join("match/matches.json").exists());
    let raw = std::fs::read(item.join("match/semantic_raw.png")).unwrap();
    let exported = image::open(w.join("labels/synth/scene_0000/pano_00.png")).unwrap().into_luma8();
    let raw = image::load_from_memory(&raw).unwrap().into_luma8();
    assert_eq!(exported.as_raw(), raw.as_raw());
    let line: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(w.join("labels/manifest.jsonl")).unwrap().lines().next().unwrap(),
    )
    .unwrap();
    assert_eq!(line["label_source"], "raw");
    let e = eval_json(&w, "raw");
    assert_eq!(e["images"], 1);
}

/// A work directory with one item whose `stage` map is `pred` (vocabulary ids).
/// A work directory over the ground-truth folder `gt` whose raw label map of `item`
/// (`dataset/scene/image`) is `pred`: the real pipeline runs (`--no-sam3`, fixture models),
/// then the map is replaced and its record re-stamped, so `eval` scores a controlled
/// prediction through the same freshness checks as a real one.
fn plant_prediction(w: &Path, gt: &Path, item: &str, pred: &image::GrayImage) {
    // The ground-truth samples are small (64×32): below the product's minimum.
    Curate::fixtures_run(gt, w).arg("--no-sam3").set("input.min_width=32").expect(0);
    let stage = w.join("work").join(item).join("match");
    let mut png = std::io::Cursor::new(Vec::new());
    pred.write_to(&mut png, image::ImageFormat::Png).unwrap();
    let bytes = png.into_inner();
    std::fs::write(stage.join("semantic_raw.png"), &bytes).unwrap();
    let mut record = json(&stage.join("stage.json"));
    record["artifacts"]["semantic_raw.png"] = curate::api::hash_bytes(&bytes).into();
    record["sizes"]["semantic_raw.png"] = bytes.len().into();
    std::fs::write(stage.join("stage.json"), serde_json::to_vec_pretty(&record).unwrap()).unwrap();
}

fn halves(left: u8, right: u8) -> image::GrayImage {
    image::GrayImage::from_fn(1024, 512, |x, _| image::Luma([if x < 512 { left } else { right }]))
}

#[test]
fn ground_truth_adapters_decode_each_datasets_encoding() {
    let vocab: Vec<String> =
        std::fs::read_to_string(root().join("configs/vocab/scannetpp_top100.txt"))
            .unwrap()
            .lines()
            .map(str::to_string)
            .collect();
    let id = |n: &str| vocab.iter().position(|v| v == n).unwrap() as u8;
    let t = tmp();

    // Stanford2D3D: wall | chair halves, <UNK> top rows and #0D0D0D bottom rows ignored.
    let w = t.path().join("stanford");
    let gt = fixture("gt/stanford2d3d");
    let img = "camera_0a70cd8d4f2b48239aaa5db59719158a_office_12_frame_equirectangular_domain";
    let item = format!("stanford2d3d/area_1/{img}");
    plant_prediction(&w, &gt, &item, &halves(id("wall"), id("office chair")));
    let o = curate_out(&[
        "eval",
        "--out",
        s(&w),
        "--gt",
        s(&gt),
        "--dataset",
        "stanford2d3d",
        "--classes",
        "shared7",
        "--json",
    ]);
    assert_eq!(code(&o), 0);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["miou"], 1.0, "office chair counts as chair; ignored rows do not count: {v}");
    assert_eq!(v["per_class"].as_object().unwrap().len(), 7);
    let gt_rows = 32 - 8; // 64×32 sample upsampled ×16
    assert_eq!(v["per_class"]["wall"]["gt_pixels"], 512 * gt_rows * 16);
    assert!(v["per_class"]["sofa"]["iou"].is_null());
    // A prediction that maps to nothing counts as wrong.
    plant_prediction(&w, &gt, &item, &halves(id("wall"), id("ceiling lamp")));
    let o = curate_out(&[
        "eval",
        "--out",
        s(&w),
        "--gt",
        s(&gt),
        "--dataset",
        "stanford2d3d",
        "--classes",
        "shared7",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["per_class"]["chair"]["iou"], 0.0);
    assert_eq!(v["miou"], 0.5);

    // Matterport3D (360FV): wall | floor, a column block (→ picture), an unlabeled block
    // (→ objects), void rows, and black RGB pixels ignored.
    let w = t.path().join("mp3d");
    let gt = fixture("gt/matterport3d");
    plant_prediction(&w, &gt, "matterport3d/17DRP5sb8fy/pano", &halves(id("wall"), id("floor")));
    let o = curate_out(&[
        "eval",
        "--out",
        s(&w),
        "--gt",
        s(&gt),
        "--dataset",
        "matterport3d",
        "--json",
    ]);
    assert_eq!(code(&o), 0);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let px = |c: &str| v["per_class"][c]["gt_pixels"].as_u64().unwrap();
    assert_eq!(px("picture"), 10 * 10 * 256, "column → picture");
    assert_eq!(px("objects"), 10 * 10 * 256, "unlabeled → objects");
    // Right half below the void rows, minus the unlabeled block and the black corner.
    assert_eq!(px("floor"), (28 * 32 - 100 - 4 * 8) * 256, "black RGB corner is void");
    assert_eq!(v["per_class"]["objects"]["iou"], 0.0);

    // A plain folder with a label PNG beside the image and a class table.
    let w = t.path().join("folder");
    let gt = fixture("gt/folder");
    plant_prediction(&w, &gt, "folder/room/pano", &halves(id("wall"), id("floor")));
    let o = curate_out(&[
        "eval",
        "--out",
        s(&w),
        "--gt",
        s(&gt),
        "--dataset",
        "synth",
        "--gt-classes",
        s(&gt.join("classes.txt")),
        "--json",
    ]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["miou"], 1.0);
    assert_eq!(v["per_class"]["wall"]["gt_pixels"], 512 * (32 - 8) * 16);
    // Without the class table the folder encoding is refused with what to pass.
    let o = curate_out(&["eval", "--out", s(&w), "--gt", s(&gt), "--dataset", "synth"]);
    assert_eq!(code(&o), 1);
    assert!(text(&o.stderr).contains("--gt-classes"));
}
