//! The round trip with an annotation tool: `curate pack --format voc` (CVAT's "Segmentation
//! mask 1.1" layout, read by Datumaro's rules), one mask's pixels repainted by a script,
//! `curate review import --format voc`, `curate run` — the labels change there and nowhere
//! else.

use std::path::Path;

use crate::util::*;

const ITEM: &str = "synth__scene_0000__pano_00";

/// Repaints the box [x0, x1) × [y0, y1) of `ITEM`'s mask with the colour of `label` from the
/// pack's own labelmap.txt (as a person would in CVAT with that label's brush).
fn repaint(voc: &Path, label: &str, (x0, y0, x1, y1): (u32, u32, u32, u32)) {
    let script = format!(
        r##"
import numpy as np
from PIL import Image
root = {root:?}
colors = {{}}
for line in open(root + "/labelmap.txt"):
    if line.strip() and not line.startswith("#"):
        name, rgb, _, _ = line.strip().split(":")
        colors[name] = [int(c) for c in rgb.split(",")]
p = root + "/SegmentationClass/{ITEM}.png"
a = np.asarray(Image.open(p).convert("RGB")).copy()
a[{y0}:{y1}, {x0}:{x1}] = colors[{label:?}]
Image.fromarray(a).save(p)
"##,
        root = voc.to_str().unwrap()
    );
    let o = run(python().arg("-c").arg(script));
    assert_eq!(code(&o), 0, "the edit script failed");
}

/// `curate review import --format voc VOC --out W`.
fn import(voc: &Path, w: &Path) -> Curate {
    Curate::new("review").args(["import", "--format", "voc"]).arg(voc).arg("--out").arg(w)
}

#[test]
fn a_mask_repainted_in_a_voc_export_changes_those_pixels_only() {
    let t = tmp();
    let w = t.path().join("W");
    Curate::fixtures_run(&fixture("synth"), &w).arg("--quiet").expect(0);
    let voc = t.path().join("voc");
    Curate::new("pack").out(&w).arg("--to").arg(&voc).args(["--format", "voc"]).expect(0);
    // Datumaro's reading rules (CVAT's importer) accept the pack.
    let o = run(python().arg(root().join("tools/reference/pack_readers.py")).arg("voc").arg(&voc));
    assert_eq!(code(&o), 0, "the VOC reader refused the pack");
    let r: serde_json::Value =
        serde_json::from_str(text(&o.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(r["masks"], 6);
    assert_eq!(r["labels"], 101, "background + the 100 classes");
    // The CVAT task archive beside it: the layout CVAT's "Segmentation mask 1.1" importer
    // reads (Datumaro's `voc` rules, transcribed), one object per instance.
    let o = run(python()
        .arg(root().join("tools/reference/pack_readers.py"))
        .arg("cvat-archive")
        .arg(&voc));
    let line = text(&o.stdout).lines().last().unwrap_or("").to_string();
    assert_eq!(code(&o), 0, "the CVAT archive reader refused the pack: {line}");
    let a: serde_json::Value = serde_json::from_str(&line).unwrap();
    assert_eq!((a["items"].as_u64(), a["members"].as_u64()), (Some(6), Some(2 + 2 * 6)), "{a}");
    assert!(a["instances"].as_u64().unwrap() > 6, "{a}");

    // Unchanged, the import records nothing.
    let o = import(&voc, &w).arg("--json").expect(0);
    assert_eq!(
        (o.json()["pixels"].as_u64(), o.json()["items_changed"].as_u64()),
        (Some(0), Some(0))
    );

    let classes: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(w.join("labels/classes.json")).unwrap()).unwrap();
    let door = classes.iter().find(|c| c["name"] == "door").unwrap()["id"].as_u64().unwrap() as u8;
    let (x0, y0, x1, y1) = (300, 180, 360, 260);
    repaint(&voc, "door", (x0, y0, x1, y1));
    let before = tree(&w.join("labels"));
    let o = import(&voc, &w).arg("--json").expect(0);
    let imported = o.json();
    assert_eq!(imported["items_changed"], 1, "{imported}");
    let label_rel = "synth/scene_0000/pano_00.png";
    let old = image::load_from_memory(&before[label_rel]).unwrap().to_luma8();
    let in_box = |x: u32, y: u32| (x0..x1).contains(&x) && (y0..y1).contains(&y);
    let expected: u64 =
        old.enumerate_pixels().filter(|(x, y, p)| in_box(*x, *y) && p.0[0] != door).count() as u64;
    assert!(expected > 0, "the box held other classes");
    assert_eq!(imported["pixels"].as_u64(), Some(expected));

    let o = Curate::fixtures_run(&fixture("synth"), &w).arg("--quiet").expect(0);
    drop(o);
    let after = tree(&w.join("labels"));
    only_the_box_changed(&before, &after, label_rel, &old, door, in_box);
    // Only that panorama was re-exported.
    let last = latest_run(&w);
    assert_eq!(last["totals"]["export"]["ran"], 1, "{}", last["totals"]);
    // It survives a rerun.
    Curate::fixtures_run(&fixture("synth"), &w).arg("--quiet").expect(0);
    assert_eq!(tree(&w.join("labels"))[label_rel], after[label_rel]);
}

#[test]
fn an_undeclared_colour_or_label_is_refused_and_nothing_is_written() {
    let t = tmp();
    let w = t.path().join("W");
    Curate::fixtures_run(&fixture("synth"), &w)
        .arg("--filter")
        .arg("*/scene_0000/*")
        .arg("--quiet")
        .expect(0);
    let voc = t.path().join("voc");
    Curate::new("pack").out(&w).arg("--to").arg(&voc).args(["--format", "voc"]).expect(0);
    // An antialiased brush: a colour no label has.
    let script = format!(
        "from PIL import Image\np = {:?}\na = Image.open(p).convert('RGB')\na.putpixel((7, 5), (1, 2, 3))\na.save(p)",
        voc.join(format!("SegmentationClass/{ITEM}.png")).to_str().unwrap()
    );
    assert_eq!(code(&run(python().arg("-c").arg(script))), 0);
    let o = import(&voc, &w).expect(1);
    assert!(o.stderr().contains("pixel (7, 5) has the colour 1,2,3"), "{}", o.stderr());
    // A label the work directory does not know.
    let lm = std::fs::read_to_string(voc.join("labelmap.txt")).unwrap();
    std::fs::write(voc.join("labelmap.txt"), format!("{lm}unicorn:1,2,3::\n")).unwrap();
    let o = import(&voc, &w).expect(1);
    assert!(o.stderr().contains("`unicorn` is not a class"), "{}", o.stderr());
    let written: Vec<String> =
        tree(&w.join("work")).into_keys().filter(|k| k.contains("overrides")).collect();
    assert!(written.is_empty(), "nothing written: {written:?}");
}

/// PyPI Datumaro 1.x imports the VOC pack with the command the card and docs/pack.md give
/// (`Dataset.import_from(PACK, "voc_segmentation")`), and its masks are the pack's, pixel
/// for pixel. Datumaro needs its own venv (`make datumaro-test` makes it and runs this).
#[test]
#[ignore = "needs PyPI Datumaro in .venv-datumaro: run `make datumaro-test`"]
fn pypi_datumaro_imports_the_voc_pack_with_the_documented_command() {
    let py = std::env::var_os("CURATE_DATUMARO_PYTHON")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| root().join(".venv-datumaro/bin/python"));
    assert!(py.exists(), "{} not found: run `make datumaro-test`", py.display());
    let t = tmp();
    let w = t.path().join("W");
    Curate::fixtures_run(&fixture("synth"), &w).arg("--quiet").expect(0);
    let voc = t.path().join("voc");
    Curate::new("pack")
        .out(&w)
        .arg("--to")
        .arg(&voc)
        .args(["--format", "voc", "--val-fraction", "0.2"])
        .expect(0);
    let card = std::fs::read_to_string(voc.join("README.md")).unwrap();
    assert!(card.contains(r#"import_from("PACK", "voc_segmentation")"#), "{card}");
    let reader = root().join("tools/reference/pack_readers.py");
    let o = run(std::process::Command::new(&py).arg(&reader).arg("datumaro").arg(&voc));
    let line = text(&o.stdout).lines().last().unwrap_or("").to_string();
    assert_eq!(code(&o), 0, "{line}\n{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_str(&line).unwrap();
    assert_eq!(v["labels"], 101, "{v}");
    assert_eq!(v["subsets"], serde_json::json!({"train": 2, "val": 4}), "{v}");
    // An edit is what Datumaro reads: 64×32 pixels repainted as floor (none were floor:
    // the box is the ceiling's) move to floor.
    let floor = v["pixels"]["floor"].as_u64().unwrap_or(0);
    repaint(&voc, "floor", (0, 0, 64, 32));
    let o = run(std::process::Command::new(&py).arg(&reader).arg("datumaro").arg(&voc));
    assert_eq!(code(&o), 0, "a repainted mask is still a valid VOC mask");
    let v: serde_json::Value =
        serde_json::from_str(text(&o.stdout).lines().last().unwrap_or("")).unwrap();
    assert_eq!(v["pixels"]["floor"].as_u64(), Some(floor + 64 * 32), "{v}");
    std::fs::write(voc.join("ImageSets/Segmentation/train.txt"), "no_such_item\n").unwrap();
    let o = run(std::process::Command::new(&py).arg(&reader).arg("datumaro").arg(&voc));
    assert_ne!(code(&o), 0, "a listed item without files must fail the import");
}
