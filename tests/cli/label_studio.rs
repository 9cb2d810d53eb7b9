//! The round trip with Label Studio: `curate pack --format label-studio` (tasks whose
//! predictions are brush regions, the labelling config), checked with Label Studio's own
//! converter package (`label_studio_converter.brush`, tools/reference/label_studio.py); one
//! region repainted with the converter's encoder, written as a Label Studio JSON export,
//! `curate review import --format label-studio`, `curate run` — the labels change there and
//! nowhere else. And what an export that does not fit is told.

use std::path::Path;

use crate::util::*;

const ITEM: &str = "synth__scene_0000__pano_00";

fn pack(w: &Path, to: &Path, extra: &[&str]) -> Curate {
    Curate::new("pack").out(w).arg("--to").arg(to).args(["--format", "label-studio"]).args(extra)
}

/// Runs tools/reference/label_studio.py; its exit code and JSON line.
fn helper(args: &[&std::ffi::OsStr]) -> (i32, serde_json::Value) {
    let o = run(python().arg(root().join("tools/reference/label_studio.py")).args(args));
    let line = text(&o.stdout).lines().last().unwrap_or("").to_string();
    let v = serde_json::from_str(&line).unwrap_or(serde_json::Value::Null);
    (code(&o), v)
}

/// `curate review import --format label-studio EXPORT --out W`.
fn import(export: &Path, w: &Path) -> Curate {
    Curate::new("review")
        .args(["import", "--format", "label-studio"])
        .arg(export)
        .arg("--out")
        .arg(w)
}

#[test]
fn label_studio_tasks_decode_to_the_labels_with_the_converters_decoder() {
    let t = tmp();
    let w = t.path().join("W");
    Curate::fixtures_run(&fixture("synth"), &w).arg("--quiet").expect(0);
    let ls = t.path().join("ls");
    pack(&w, &ls, &[]).expect(0);
    let (rc, v) = helper(&["check".as_ref(), ls.as_os_str()]);
    assert_eq!(rc, 0, "the converter's reading of the pack: {v}");
    assert_eq!(v["tasks"], 6, "{v}");
    assert!(v["regions"].as_u64().unwrap() > 6, "more than one region per panorama: {v}");
    // It still reads once moved (the paths are below the document root, the pack).
    let moved = t.path().join("moved");
    std::fs::rename(&ls, &moved).unwrap();
    let (rc, v) = helper(&["check".as_ref(), moved.as_os_str()]);
    assert_eq!(rc, 0, "after the move: {v}");
    // Shown to fail: one region's label changed.
    let tasks = moved.join("tasks.json");
    let mut j: serde_json::Value = serde_json::from_slice(&std::fs::read(&tasks).unwrap()).unwrap();
    let r = &mut j[0]["predictions"][0]["result"][0]["value"]["brushlabels"][0];
    *r = serde_json::json!(if r == "wall" { "floor" } else { "wall" });
    std::fs::write(&tasks, serde_json::to_vec(&j).unwrap()).unwrap();
    let (rc, v) = helper(&["check".as_ref(), moved.as_os_str()]);
    assert_ne!(rc, 0, "a relabelled region must fail the check: {v}");

    // A pack below a shared document root names its path below it.
    let root_dir = t.path().join("root");
    let sub = root_dir.join("packs/ls");
    pack(&w, &sub, &["--label-studio-root", root_dir.to_str().unwrap()]).expect(0);
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sub.join("tasks.json")).unwrap()).unwrap();
    let url = j[0]["data"]["image"].as_str().unwrap();
    assert!(url.starts_with("/data/local-files/?d=packs/ls/images/"), "{url}");
    let rel = url.trim_start_matches("/data/local-files/?d=");
    assert!(root_dir.join(rel).is_file(), "{rel} is not a file below the root");
    let o = pack(&w, &t.path().join("elsewhere"), &["--label-studio-root", sub.to_str().unwrap()])
        .expect(1);
    assert!(o.stderr().contains("is not inside it"), "{}", o.stderr());
    let o = Curate::new("pack")
        .out(&w)
        .arg("--to")
        .arg(t.path().join("voc"))
        .args(["--format", "voc", "--label-studio-root"])
        .arg(&root_dir)
        .expect(1);
    assert!(o.stderr().contains("is for --format label-studio"), "{}", o.stderr());
}

#[test]
fn a_region_repainted_in_label_studio_changes_those_pixels_only() {
    let t = tmp();
    let w = t.path().join("W");
    Curate::fixtures_run(&fixture("synth"), &w).arg("--quiet").expect(0);
    let ls = t.path().join("ls");
    pack(&w, &ls, &[]).expect(0);
    // The tasks submitted unchanged record nothing.
    let same = t.path().join("same.json");
    let (rc, v) = helper(&[
        "edit".as_ref(),
        ls.as_os_str(),
        ITEM.as_ref(),
        "door".as_ref(),
        "0".as_ref(),
        "0".as_ref(),
        "0".as_ref(),
        "0".as_ref(),
        same.as_os_str(),
    ]);
    assert_eq!(rc, 0, "{v}");
    let o = import(&same, &w).arg("--json").expect(0);
    assert_eq!(
        (o.json()["pixels"].as_u64(), o.json()["items_changed"].as_u64()),
        (Some(0), Some(0))
    );
    assert_eq!(o.json()["files"], 2, "two annotated tasks: {}", o.json());
    assert_eq!(o.json()["unannotated"], 4, "{}", o.json());

    let classes: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(w.join("labels/classes.json")).unwrap()).unwrap();
    let door = classes.iter().find(|c| c["name"] == "door").unwrap()["id"].as_u64().unwrap() as u8;
    let (x0, y0, x1, y1) = (300u32, 180u32, 360u32, 260u32);
    let export = t.path().join("export.json");
    let (rc, v) = helper(&[
        "edit".as_ref(),
        ls.as_os_str(),
        ITEM.as_ref(),
        "door".as_ref(),
        x0.to_string().as_ref(),
        y0.to_string().as_ref(),
        x1.to_string().as_ref(),
        y1.to_string().as_ref(),
        export.as_os_str(),
    ]);
    assert_eq!(rc, 0, "{v}");
    let before = tree(&w.join("labels"));
    let o = import(&export, &w).arg("--json").expect(0);
    let imported = o.json();
    assert_eq!(imported["items_changed"], 1, "{imported}");
    let label_rel = "synth/scene_0000/pano_00.png";
    let old = image::load_from_memory(&before[label_rel]).unwrap().to_luma8();
    let in_box = |x: u32, y: u32| (x0..x1).contains(&x) && (y0..y1).contains(&y);
    let expected: u64 =
        old.enumerate_pixels().filter(|(x, y, p)| in_box(*x, *y) && p.0[0] != door).count() as u64;
    assert!(expected > 0, "the box held other classes");
    assert_eq!(imported["pixels"].as_u64(), Some(expected));
    // The same export again: the same patch, nothing changes.
    let o = import(&export, &w).arg("--json").expect(0);
    assert_eq!(o.json()["items_changed"], 0, "{}", o.json());

    Curate::fixtures_run(&fixture("synth"), &w).arg("--quiet").expect(0);
    let after = tree(&w.join("labels"));
    only_the_box_changed(&before, &after, label_rel, &old, door, in_box);
    let last = latest_run(&w);
    assert_eq!(last["totals"]["export"]["ran"], 1, "only that panorama was re-exported");
    // A pack made now carries the correction, and its tasks import as no change.
    let ls2 = t.path().join("ls2");
    pack(&w, &ls2, &[]).expect(0);
    let (rc, v) = helper(&["check".as_ref(), ls2.as_os_str()]);
    assert_eq!(rc, 0, "{v}");
    let o = import(&export, &w).arg("--json").expect(0);
    assert_eq!(o.json()["items_changed"], 0, "{}", o.json());
}

/// The first task of `ls`'s tasks.json as an export with its prediction submitted as the
/// annotation, after `edit` changes it.
fn export_with(ls: &Path, out: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let tasks: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ls.join("tasks.json")).unwrap()).unwrap();
    let mut task = tasks[0].clone();
    task["id"] = serde_json::json!(7);
    task["annotations"] = serde_json::json!([{"id": 70, "was_cancelled": false, "result": task["predictions"][0]["result"]}]);
    edit(&mut task);
    std::fs::write(out, serde_json::to_vec(&serde_json::json!([task])).unwrap()).unwrap();
}

/// A change to an export's task.
type Edit = dyn FnOnce(&mut serde_json::Value);

#[test]
fn a_label_studio_export_that_does_not_fit_is_refused_naming_the_task() {
    let t = tmp();
    let w = t.path().join("W");
    Curate::fixtures_run(&fixture("synth"), &w)
        .arg("--filter")
        .arg("*/scene_0000/*")
        .arg("--quiet")
        .expect(0);
    let ls = t.path().join("ls");
    pack(&w, &ls, &[]).expect(0);
    let export = t.path().join("export.json");
    let cases: Vec<(&str, Box<Edit>)> = vec![
        (
            "`unicorn` is not a class",
            Box::new(|t| {
                t["annotations"][0]["result"][0]["value"]["brushlabels"] =
                    serde_json::json!(["unicorn"])
            }),
        ),
        (
            "drawn on a 512×512 image, but the item's labels are 1024×512",
            Box::new(|t| {
                t["annotations"][0]["result"][0]["original_width"] = serde_json::json!(512)
            }),
        ),
        ("nope is no item of", Box::new(|t| t["data"]["curate_item"] = serde_json::json!("nope"))),
        (
            "labels changed since the pack",
            Box::new(|t| t["data"]["curate_base"] = serde_json::json!("0")),
        ),
        (
            "has 2 annotations (70, 71)",
            Box::new(|t| {
                let mut second = t["annotations"][0].clone();
                second["id"] = serde_json::json!(71);
                t["annotations"].as_array_mut().unwrap().push(second);
            }),
        ),
        (
            "a `rectanglelabels` result",
            Box::new(|t| {
                t["annotations"][0]["result"][0]["type"] = serde_json::json!("rectanglelabels")
            }),
        ),
        (
            "the RLE ends after",
            Box::new(|t| {
                let rle = t["annotations"][0]["result"][0]["value"]["rle"].as_array_mut().unwrap();
                rle.truncate(rle.len() / 2);
            }),
        ),
    ];
    for (want, edit) in cases {
        export_with(&ls, &export, edit);
        let o = import(&export, &w).expect(1);
        let err = o.stderr();
        assert!(err.contains("task 7") && err.contains(want), "want `{want}` naming task 7: {err}");
    }
    let written: Vec<String> =
        tree(&w.join("work")).into_keys().filter(|k| k.contains("overrides")).collect();
    assert!(written.is_empty(), "nothing written: {written:?}");
    std::fs::write(&export, "{\"not\": \"a list\"}").unwrap();
    let o = import(&export, &w).expect(1);
    assert!(o.stderr().contains("not a Label Studio JSON export"), "{}", o.stderr());
}
