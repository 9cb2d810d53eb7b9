//! The `panst3r` stage with graphs exported for the crops as they are (192×256) and for crops
//! upsampled to the released checkpoints' 384×512.

use std::path::{Path, PathBuf};

use crate::util::*;

/// A copy of the fixture PanSt3R graph whose `images` input is fixed at `h × w` (the stand-in's
/// operators work at any size and answer at half of it, as the real graph does).
fn fixed_size_graph(dir: &Path, h: u32, w: u32) -> PathBuf {
    let out = dir.join(format!("panst3r_{h}x{w}.onnx"));
    let script = r#"
import sys, onnx
m = onnx.load(sys.argv[1])
dims = m.graph.input[0].type.tensor_type.shape.dim
assert m.graph.input[0].name == "images"
dims[3].ClearField("dim_param"); dims[3].dim_value = int(sys.argv[3])
dims[4].ClearField("dim_param"); dims[4].dim_value = int(sys.argv[4])
onnx.save(m, sys.argv[2])
"#;
    let o = run(python()
        .arg("-c")
        .arg(script)
        .arg(fixture("models/panst3r/panst3r.onnx"))
        .arg(&out)
        .arg(h.to_string())
        .arg(w.to_string()));
    assert!(o.status.success());
    out
}

fn label_maps(w: &Path) -> Vec<image::GrayImage> {
    let item = w.join("work/synth/scene_0000/pano_00/panst3r/regions");
    (0..15).map(|i| image::open(item.join(format!("{i:02}.png"))).unwrap().to_luma8()).collect()
}

#[test]
fn a_graph_for_384x512_crops_gets_them_upsampled_and_labels_the_crops_at_their_size() {
    let t = tmp();
    let input = fixture("synth");
    let run = |w: &Path, sets: &[String]| {
        let mut c = Curate::fixtures_run(&input, w)
            .arg("--filter")
            .arg("synth/scene_0000/pano_00")
            .only("panst3r");
        for s in sets {
            c = c.set(s);
        }
        c
    };
    let (w1, w2) = (t.path().join("W1"), t.path().join("W2"));
    for w in [&w1, &w2] {
        Curate::fixtures_run(&input, w)
            .arg("--filter")
            .arg("synth/scene_0000/pano_00")
            .only("project")
            .expect(0);
    }
    run(&w1, &[]).expect(0);
    let g512 = fixed_size_graph(t.path(), 384, 512);
    run(&w2, &[format!("panst3r.model={}", g512.display())]).expect(0);
    let (a, b) = (label_maps(&w1), label_maps(&w2));
    let (mut same, mut all) = (0u64, 0u64);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(y.dimensions(), (256, 192), "labels at the crop size");
        same += x.pixels().zip(y.pixels()).filter(|(p, q)| p == q).count() as u64;
        all += (256 * 192) as u64;
    }
    let agree = same as f64 / all as f64;
    // The same stand-in on ×2 bilinear crops: nearly the same labels, not the same bytes.
    assert!(agree > 0.9, "labels from upsampled crops agree on {:.1}% of pixels", 100.0 * agree);
    assert!(agree < 1.0, "the input really was upsampled");

    // A dynamic graph told to take ×2 crops behaves like the fixed one.
    let w3 = t.path().join("W3");
    Curate::fixtures_run(&input, &w3)
        .arg("--filter")
        .arg("synth/scene_0000/pano_00")
        .only("project")
        .expect(0);
    run(&w3, &["panst3r.input_scale=2".into()]).expect(0);
    assert_eq!(label_maps(&w3), b);
}

#[test]
fn graphs_for_other_sizes_or_a_contradicting_setting_are_refused_with_what_to_export() {
    let t = tmp();
    let input = fixture("synth");
    let w = t.path().join("W");
    Curate::fixtures_run(&input, &w)
        .arg("--filter")
        .arg("synth/scene_0000/pano_00")
        .only("project")
        .expect(0);
    let odd = fixed_size_graph(t.path(), 320, 320);
    let o = Curate::fixtures_run(&input, &w)
        .only("panst3r")
        .set(&format!("panst3r.model={}", odd.display()))
        .expect(1);
    let err = o.stderr();
    assert!(err.contains("takes 320x320 images, but the crops are 192x256"), "{err}");
    assert!(err.contains("--height 384 --width 512"), "{err}");
    let g512 = fixed_size_graph(t.path(), 384, 512);
    let o = Curate::fixtures_run(&input, &w)
        .only("panst3r")
        .set(&format!("panst3r.model={}", g512.display()))
        .set("panst3r.input_scale=1")
        .expect(1);
    assert!(o.stderr().contains("panst3r.input_scale = 1"), "{}", o.stderr());
    let o = Curate::fixtures_run(&input, &w).only("panst3r").set("panst3r.input_scale=3").expect(1);
    assert!(o.stderr().contains("panst3r.input_scale"), "{}", o.stderr());
}
