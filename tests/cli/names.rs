//! Item names and discovery (issue 20): names of every script stay readable and distinct,
//! `datasets` lists every collision and every input it passes over, `synth` never mixes
//! two datasets.

use crate::util::*;

fn copy_pano(to: &std::path::Path) {
    std::fs::create_dir_all(to.parent().unwrap()).unwrap();
    std::fs::copy(fixture("synth/scene_0000/pano_00/rgb.jpg"), to).unwrap();
}

#[test]
fn names_in_any_script_are_distinct_readable_items_and_ascii_names_are_unchanged() {
    let t = tmp();
    let input = t.path().join("in");
    for name in ["客厅.jpg", "卧室.jpg", "Küche.jpg", "कमरा.jpg", "living room.jpg"] {
        copy_pano(&input.join("房子").join(name));
    }
    let w = t.path().join("W");
    let o = Curate::fixtures_run(&input, &w).only("project").expect(0);
    let dirs: Vec<String> = std::fs::read_dir(w.join("work/folder/房子"))
        .unwrap_or_else(|e| panic!("{e}: {}", o.stderr()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    assert_eq!(dirs, ["Küche", "living_room", "कमरा", "卧室", "客厅"], "{}", o.stderr());
    // The fixtures' item keys are what they always were.
    let st = Curate::new("datasets").input(&fixture("synth")).arg("--json").expect(0).json();
    let keys: Vec<String> = st["records"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| format!("{}/{}/{}", r["dataset"], r["scene_id"], r["image_id"]).replace('"', ""))
        .collect();
    assert_eq!(keys[0], "synth/scene_0000/pano_00");
    assert_eq!(keys.len(), 6);
}

#[test]
fn datasets_lists_every_collision_every_non_image_hidden_folder_and_bad_viewpoint() {
    let t = tmp();
    let input = t.path().join("in");
    // Two collisions: `a b`/`a_b` and `c d`/`c_d`.
    for name in ["a b.jpg", "a_b.jpg", "c d.jpg", "c_d.jpg", "ok.jpg"] {
        copy_pano(&input.join("s").join(name));
    }
    std::fs::write(input.join("s/empty.jpg"), b"").unwrap();
    std::fs::write(input.join("s/garbage.jpg"), b"this is no image at all").unwrap();
    copy_pano(&input.join(".hidden/x.jpg"));
    let o = Curate::new("datasets").input(&input).expect(1);
    let out = o.stdout();
    assert!(out.contains("2 item name(s) taken by more than one input"), "{out}");
    assert!(out.contains("folder/s/a_b") && out.contains("folder/s/c_d"), "{out}");
    assert!(out.contains("empty.jpg: empty file"), "{out}");
    assert!(out.contains("garbage.jpg: not an image"), "{out}");
    assert!(out.contains(".hidden: hidden folder"), "{out}");
    // `run` refuses the input and names both collisions.
    let o = Curate::fixtures_run(&input, &t.path().join("W")).only("project").expect(1);
    assert!(
        o.stderr().contains("folder/s/a_b") && o.stderr().contains("folder/s/c_d"),
        "{}",
        o.stderr()
    );

    // Realsee3D: a viewpoints.txt entry naming no panorama is said.
    let r = t.path().join("realsee/scene_00001");
    copy_pano(&r.join("viewpoints/vp0/panoImage_1600.jpg"));
    std::fs::write(r.join("viewpoints.txt"), "vp0\nvp9\nvp0\n").unwrap();
    let o = Curate::new("datasets").input(&t.path().join("realsee")).expect(0);
    let out = o.stdout();
    assert!(out.contains("1 panorama(s)"), "{out}");
    assert!(out.contains("line 2: viewpoint `vp9` has no"), "{out}");
    assert!(out.contains("line 3: viewpoint `vp0` is listed twice"), "{out}");
}

#[test]
fn synth_into_an_existing_folder_is_refused_and_bad_options_are_usage_errors() {
    let t = tmp();
    let out = t.path().join("s");
    let synth = |extra: &[&str]| {
        Curate::new("synth")
            .arg("--out")
            .arg(&out)
            .args(["--scenes", "1", "--panos", "1", "--width", "64"])
            .args(extra)
    };
    synth(&[]).expect(0);
    let before = tree(&out);
    let o = synth(&["--seed", "9"]).expect(1);
    assert!(o.stderr().contains("exists and is not empty"), "{}", o.stderr());
    assert_eq!(tree(&out), before, "nothing mixed in");
    let o =
        Curate::new("synth").arg("--out").arg(t.path().join("n")).args(["--width", "63"]).expect(1);
    assert!(o.stderr().contains("--width"), "{}", o.stderr());
}
