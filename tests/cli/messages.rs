//! Messages and exit codes (issue 20): `--quiet` still names failures, τ values that can
//! never match are refused.

use crate::util::*;

#[test]
fn quiet_hides_progress_but_never_a_failed_item() {
    let t = tmp();
    let input = t.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    let good = std::fs::read(fixture("synth/scene_0000/pano_00/rgb.jpg")).unwrap();
    std::fs::write(input.join("bad.jpg"), &good[..good.len() / 3]).unwrap();
    std::fs::write(input.join("good.jpg"), &good).unwrap();
    let w = t.path().join("W");
    let o = Curate::fixtures_run(&input, &w).only("project").arg("--quiet").expect(3);
    let err = o.stderr();
    assert!(err.contains("1 item(s) failed") && err.contains("bad"), "{err}");
    assert!(!err.contains("ran "), "no totals when quiet: {err}");
    // A clean quiet run prints nothing.
    let o = Curate::fixtures_run(&fixture("synth"), &t.path().join("W2"))
        .only("project")
        .arg("--quiet")
        .expect(0);
    assert_eq!(o.stderr(), "", "quiet and nothing failed");
}

#[test]
fn a_threshold_that_can_never_match_is_refused() {
    let t = tmp();
    let o = Curate::fixtures_run(&fixture("synth"), &t.path().join("W"))
        .set("match.iou_threshold=1")
        .expect(1);
    assert!(o.stderr().contains("match.iou_threshold"), "{}", o.stderr());
    assert!(o.stderr().contains("below 1"), "{}", o.stderr());
}

/// The run record of the only run in `w`.
fn record(w: &std::path::Path) -> serde_json::Value {
    let runs = tree(&w.join("runs"));
    assert_eq!(runs.len(), 1, "one run record");
    serde_json::from_slice(runs.values().next().unwrap()).unwrap()
}

#[test]
fn an_item_with_no_mask_or_no_label_at_all_is_named_and_counted() {
    let t = tmp();
    let one = |w: &std::path::Path| {
        Curate::fixtures_run(&fixture("synth"), w)
            .arg("--filter")
            .arg("synth/scene_0000/pano_00")
            .set("sam3.points_per_side=8")
            .set("sam3.points_per_side_y=4")
    };
    // Masks, but a threshold no match reaches: nothing gets a class.
    let w = t.path().join("nolabel");
    let o = one(&w).set("match.iou_threshold=0.999").expect(0);
    let err = o.stderr();
    assert!(
        err.contains("warning: synth/scene_0000/pano_00: no pixel got a label"),
        "the item is named: {err}"
    );
    assert!(err.contains("lower match.iou_threshold"), "what to do: {err}");
    assert!(err.contains("1 item(s) have no label at all: 0 with no SAM3 mask, 1 with"), "{err}");
    let r = record(&w);
    assert_eq!(r["unlabelled_counts"], serde_json::json!({"no_label": 1}), "{r}");
    assert_eq!(r["unlabelled"][0]["item"], "synth/scene_0000/pano_00");
    // No mask at all: thresholds no mask passes.
    let w = t.path().join("nomask");
    let o = one(&w)
        .set("sam3.pred_iou_thresh=1")
        .set("sam3.stability_score_thresh=1")
        .arg("--quiet")
        .expect(0);
    let err = o.stderr();
    assert!(
        err.contains("warning: synth/scene_0000/pano_00: SAM3 found no mask on this panorama"),
        "named even when quiet: {err}"
    );
    let r = record(&w);
    assert_eq!(r["unlabelled_counts"], serde_json::json!({"no_mask": 1}), "{r}");
    // A normal run warns about nothing.
    let o = one(&t.path().join("fine")).expect(0);
    assert!(!o.stderr().contains("warning:"), "{}", o.stderr());
    assert_eq!(record(&t.path().join("fine"))["unlabelled"], serde_json::json!([]));
}

#[test]
fn an_os_error_is_said_once() {
    let t = tmp();
    let missing = t.path().join("nowhere.toml");
    let o = Curate::new("run")
        .input(&fixture("synth"))
        .out(&t.path().join("W"))
        .config(&missing)
        .expect(1);
    let err = o.stderr();
    assert!(err.contains(&missing.display().to_string()), "names the file: {err}");
    assert_eq!(err.matches("No such file or directory").count(), 1, "once: {err}");
    let o = Curate::new("datasets").input(&t.path().join("nothing-here")).output();
    let err = o.stderr();
    assert_eq!(err.matches("No such file or directory").count(), 1, "once: {err}");
}

#[test]
fn config_errors_name_the_file_or_the_set_that_gave_the_value() {
    let t = tmp();
    let file = t.path().join("bad.toml");
    let fails = |c: Curate| {
        let o = c.input(&fixture("synth")).out(&t.path().join("W")).expect(1);
        let err = o.stderr();
        assert!(!err.contains("(config)"), "{err}");
        err
    };
    // A wrong type and a value out of range, each from a `--set` and from a file.
    let err = fails(Curate::new("run").set("sam3.points_per_side=many"));
    assert!(
        err.contains("sam3.points_per_side") && err.contains("--set sam3.points_per_side=many"),
        "{err}"
    );
    let err = fails(Curate::new("run").set("erp.width=3"));
    assert!(err.contains("(--set erp.width=3)"), "{err}");
    std::fs::write(&file, "[sam3]\npoints_per_side = \"many\"\n").unwrap();
    let err = fails(Curate::new("run").config(&file));
    assert!(err.contains(&format!("({})", file.display())), "{err}");
    std::fs::write(&file, "[erp]\nwidth = 3\n").unwrap();
    let err = fails(Curate::new("run").config(&file));
    assert!(err.contains(&format!("({})", file.display())), "{err}");
    // The last one to set a key is the one named.
    let err = fails(Curate::new("run").config(&file).set("erp.width=5"));
    assert!(err.contains("(--set erp.width=5)"), "{err}");
}

#[test]
fn a_decoder_message_and_the_advice_after_it_are_two_sentences() {
    let t = tmp();
    let input = t.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    // A PNG whose last chunk checksum is gone, and a JPEG whose frame header is garbage:
    // the decoders' own messages end with a full stop (the JPEG's inside quotes).
    let mut png = Vec::new();
    image::RgbImage::new(128, 64)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let n = png.len();
    png[n - 20..].fill(0);
    std::fs::write(input.join("crc.png"), &png).unwrap();
    let mut jpeg = std::fs::read(fixture("synth/scene_0000/pano_00/rgb.jpg")).unwrap();
    jpeg[20..400].fill(0x41);
    std::fs::write(input.join("sof.jpg"), &jpeg).unwrap();
    let o = Curate::fixtures_run(&input, &t.path().join("W"))
        .only("project")
        .set("input.min_width=64")
        .expect(3);
    let err = o.stderr();
    assert_eq!(err.matches("Replace or remove the file").count(), 2, "{err}");
    assert!(!err.contains(".."), "no doubled full stop: {err}");
    assert!(!err.contains(".\"."), "no full stop before the closing quote and one after: {err}");
}

#[test]
fn a_negative_val_fraction_is_read_as_a_value_and_refused_by_its_range() {
    let t = tmp();
    for v in ["-0.1", "-1", "1.5"] {
        let o = Curate::new("pack")
            .out(&t.path().join("W"))
            .arg("--to")
            .arg(t.path().join("ds"))
            .arg("--format")
            .arg("hf")
            .arg("--val-fraction")
            .arg(v)
            .expect(1);
        let err = o.stderr();
        assert!(err.contains(&format!("'{v}'")) && err.contains("--val-fraction"), "{err}");
        assert!(err.contains("[0, 1]"), "the range: {err}");
        assert!(!err.contains("unexpected argument"), "not taken for a flag: {err}");
    }
}

#[test]
fn models_inspect_and_datasets_exit_1_for_usage_and_2_for_io_errors() {
    let t = tmp();
    let graph = fixture("models/sam3/vision_encoder.onnx");
    let bad_config = t.path().join("bad.toml");
    std::fs::write(&bad_config, "[nope]\nx = 1\n").unwrap();
    // Usage: a missing or unknown argument, a bad configuration, an unknown adapter.
    Curate::new("models").arg("inspect").expect(1);
    Curate::new("models").arg("inspect").arg(&graph).arg("--bogus").expect(1);
    Curate::new("models").arg("inspect").arg(&graph).config(&bad_config).expect(1);
    Curate::new("datasets").expect(1);
    Curate::new("datasets").input(&fixture("synth")).arg("--bogus").expect(1);
    Curate::new("datasets").input(&fixture("synth")).arg("--dataset").arg("nope").expect(1);
    // I/O: a file or folder that cannot be read.
    Curate::new("models").arg("inspect").arg(t.path().join("gone.onnx")).expect(2);
    Curate::new("models").arg("inspect").arg(t.path()).expect(2);
    Curate::new("datasets").input(&t.path().join("gone")).expect(2);
    let looped = t.path().join("loop");
    std::os::unix::fs::symlink(&looped, &looped).unwrap();
    let o = Curate::new("datasets").input(&looped).expect(2);
    assert!(o.stderr().contains(&looped.display().to_string()), "{}", o.stderr());
}
