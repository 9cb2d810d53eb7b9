//! Stage `project`: artifacts, geometry against an independent reference, orientation.

use crate::util::*;

#[test]
fn synth_then_project_writes_crops_and_cameras_as_the_spec_says() {
    let t = tmp();
    let s = t.path().join("S");
    let w = t.path().join("W");
    let o = curate_out(&[
        "synth",
        "--out",
        s.to_str().unwrap(),
        "--scenes",
        "1",
        "--panos",
        "1",
        "--width",
        "512",
    ]);
    assert_eq!(code(&o), 0);
    let o = curate_out(&[
        "stage",
        "project",
        "--input",
        s.to_str().unwrap(),
        "--out",
        w.to_str().unwrap(),
        "--set",
        "erp.width=512",
    ]);
    assert_eq!(code(&o), 0);
    // It says what it ran, and only that: no progress or totals for the stages it skipped.
    let log = text(&o.stderr);
    assert!(log.contains("stages: project\n"), "{log}");
    for other in ["sam3", "panst3r", "match", "verify", "export"] {
        assert!(!log.contains(other), "`{other}` reported by `stage project`: {log}");
    }
    assert!(!w.join("labels").exists(), "`stage project` wrote labels/");
    let dir = w.join("work/synth/scene_0000/pano_00/project");
    for i in 0..15 {
        let img = rgb(&dir.join(format!("crops/{i:02}.png")));
        assert_eq!(img.dimensions(), (256, 192));
    }
    assert!(!dir.join("crops/15.png").exists());
    let cams = json(&dir.join("cameras.json"));
    assert_eq!(cams["erp"]["width"], 512);
    assert_eq!(cams["erp"]["height"], 256);
    let crops = cams["crops"].as_array().unwrap();
    assert_eq!(crops.len(), 15);
    for (i, c) in crops.iter().enumerate() {
        assert_eq!(c["index"], i);
        assert_eq!(c["view"], i / 3);
        assert_eq!(c["row"], i % 3);
        let f = c["fx"].as_f64().unwrap();
        assert!((f - 107.0).abs() < 0.1, "f = {f}");
        assert_eq!(c["fy"], c["fx"]);
        assert_eq!(c["cx"], 128.0);
        assert_eq!(c["cy"].as_f64().unwrap(), 224.0 - 128.0 * (i % 3) as f64);
        assert!((c["yaw_deg"].as_f64().unwrap() - 72.0 * (i / 3) as f64).abs() < 1e-6);
        assert_eq!(c["pitch_deg"], 0.0);
    }
    assert_eq!(
        crops[0]["world_from_camera"],
        serde_json::json!([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    );
    let rec = json(&dir.join("stage.json"));
    assert_eq!(rec["status"], "done");
    assert_eq!(rec["stage"], "project");
    assert!(rec["inputs"]["source"].is_string());
}

fn real_pano_input(t: &tempfile::TempDir) -> std::path::PathBuf {
    let input = t.path().join("in/room");
    std::fs::create_dir_all(&input).unwrap();
    std::fs::copy(fixture("images/real_indoor_pano_1024x512.png"), input.join("hotel.png"))
        .unwrap();
    input.parent().unwrap().to_path_buf()
}

#[test]
fn crops_agree_with_an_independent_numpy_reference_on_a_real_panorama() {
    let t = tmp();
    let input = real_pano_input(&t);
    let w = t.path().join("W");
    let o = curate_out(&[
        "stage",
        "project",
        "--input",
        input.to_str().unwrap(),
        "--out",
        w.to_str().unwrap(),
    ]);
    assert_eq!(code(&o), 0);
    let refdir = t.path().join("ref");
    let o = run(python()
        .arg(root().join("tools/reference/erp_to_crops.py"))
        .arg(fixture("images/real_indoor_pano_1024x512.png"))
        .arg(&refdir));
    assert!(o.status.success());
    let f_ref: f64 = text(&o.stdout).trim().parse().unwrap();
    assert!((f_ref - 107.0).abs() < 0.1);
    let dir = w.join("work/folder/room/hotel/project/crops");
    let mut worst = 0.0f64;
    for i in 0..15 {
        let a = rgb(&dir.join(format!("{i:02}.png")));
        let b = rgb(&refdir.join(format!("{i:02}.png")));
        assert_eq!(a.dimensions(), b.dimensions());
        let diff: f64 = a
            .as_raw()
            .iter()
            .zip(b.as_raw())
            .map(|(x, y)| (*x as f64 - *y as f64).abs())
            .sum::<f64>()
            / a.as_raw().len() as f64;
        let max = a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
        eprintln!("crop {i:02}: mean abs diff {diff:.4}, max {max}");
        assert!(diff < 1.0, "crop {i}: mean abs diff {diff}");
        assert!(max <= 3, "crop {i}: max diff {max}");
        worst = worst.max(diff);
    }
    eprintln!("worst mean abs diff {worst:.4}");
}

#[test]
fn orientation_matches_the_convention_test_pattern() {
    // py360convert's pattern: +Z red at the centre, +X green to its right, −X yellow to its
    // left, −Z blue at the seam, +Y magenta at the top, −Y cyan at the bottom.
    let t = tmp();
    let input = t.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    std::fs::copy(
        fixture("images/convention_test_equirec_1024x512.png"),
        input.join("pattern.png"),
    )
    .unwrap();
    let w = t.path().join("W");
    let o = curate_out(&[
        "stage",
        "project",
        "--input",
        input.to_str().unwrap(),
        "--out",
        w.to_str().unwrap(),
    ]);
    assert_eq!(code(&o), 0);
    let dir = w.join("work/folder/root/pattern/project/crops");
    let crop = |i: usize| rgb(&dir.join(format!("{i:02}.png")));
    let is =
        |p: &image::Rgb<u8>, want: [u8; 3]| p.0.iter().zip(want).all(|(a, b)| a.abs_diff(b) < 60);
    let (red, green, yellow, blue, magenta, cyan) =
        ([255, 0, 0], [115, 250, 30], [255, 255, 0], [30, 50, 255], [220, 60, 255], [30, 255, 255]);
    // View 0, middle row: +Z in the middle; the face edge at ±45° longitude lies inside the
    // 100° crop, so green shows at the right edge and yellow at the left edge.
    let mid = crop(1);
    for (x, y) in [(40, 96), (210, 96), (128, 20), (128, 170)] {
        assert!(is(mid.get_pixel(x, y), red), "({x}, {y}) is +Z: {:?}", mid.get_pixel(x, y));
    }
    // The label "+Z" reads upright and unmirrored: the "+" (left) is left of the "Z".
    let white = |x: u32, y: u32| mid.get_pixel(x, y).0.iter().all(|&c| c > 200);
    let cols: Vec<u32> = (0..256).filter(|&x| (60..130).any(|y| white(x, y))).collect();
    assert!(
        !cols.is_empty() && cols[0] > 70 && *cols.last().unwrap() < 180,
        "label in the middle: {cols:?}"
    );
    assert!(is(mid.get_pixel(250, 96), green), "right edge is +X: {:?}", mid.get_pixel(250, 96));
    assert!(is(mid.get_pixel(5, 96), yellow), "left edge is −X: {:?}", mid.get_pixel(5, 96));
    // Row 0 looks up (+Y), row 2 looks down (−Y).
    assert!(
        is(crop(0).get_pixel(128, 5), magenta),
        "top of row 0 is +Y: {:?}",
        crop(0).get_pixel(128, 5)
    );
    assert!(
        is(crop(2).get_pixel(128, 186), cyan),
        "bottom of row 2 is −Y: {:?}",
        crop(2).get_pixel(128, 186)
    );
    // View 1 (yaw 72°) looks mostly at +X; views 2 and 3 (144°, 216°) at −Z; view 4 (288°) at −X.
    assert!(is(crop(4).get_pixel(128, 20), green), "{:?}", crop(4).get_pixel(128, 20));
    assert!(is(crop(7).get_pixel(128, 20), blue), "{:?}", crop(7).get_pixel(128, 20));
    assert!(is(crop(10).get_pixel(128, 20), blue), "{:?}", crop(10).get_pixel(128, 20));
    assert!(is(crop(13).get_pixel(128, 20), yellow), "{:?}", crop(13).get_pixel(128, 20));
}

#[test]
fn explain_reports_focal_fovs_and_coverage() {
    let o = curate_out(&["project", "--explain", "--json"]);
    assert_eq!(code(&o), 0);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!((v["focal_px"].as_f64().unwrap() - 107.0).abs() < 0.1);
    assert!((v["hfov_deg"].as_f64().unwrap() - 100.0).abs() < 0.5);
    let cov = v["coverage"]["pixel_fraction"].as_f64().unwrap();
    assert!(cov > 0.6 && cov < 0.8, "{cov}");
    let o = curate_out(&[
        "project",
        "--explain",
        "--json",
        "--set",
        "projection.views=4",
        "--set",
        "projection.overlap_h=82",
    ]);
    assert_eq!(code(&o), 0);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let f = v["focal_px"].as_f64().unwrap();
    assert!((f - 77.0).abs() < 0.5, "4 views, o_h 82 → f ≈ 77 px, got {f}");
    let o = curate_out(&["project", "--explain"]);
    let out = text(&o.stdout);
    assert!(
        out.contains("focal length f       107.000 px")
            && out.contains("horizontal FOV       100.2"),
        "{out}"
    );
}

#[test]
fn all_eight_ablation_grids_load_from_config() {
    for (views, rows, w, h, oh, ov) in [
        (4, 2, 256, 256, 82, 96),
        (4, 3, 256, 192, 82, 64),
        (4, 4, 256, 160, 82, 64),
        (4, 5, 256, 144, 82, 64),
        (5, 2, 256, 256, 85, 96),
        (5, 3, 256, 192, 85, 64),
        (5, 4, 256, 160, 85, 64),
        (5, 5, 256, 144, 85, 64),
    ] {
        let file = root().join(format!("configs/ablation/grid_{views}x{rows}.toml"));
        let o = curate_out(&["project", "--explain", "--json", "--config", file.to_str().unwrap()]);
        assert_eq!(code(&o), 0, "{}", file.display());
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["views"], views);
        assert_eq!(v["rows"], rows);
        assert_eq!(v["crop"]["width"], w);
        assert_eq!(v["crop"]["height"], h);
        assert!((v["overlap_h_px"].as_f64().unwrap() - oh as f64).abs() < 1e-6);
        assert_eq!(v["view"]["height"], rows * h - (rows - 1) * ov);
    }
}
