//! `curate datasets` and input handling: formats, sizes, refusals.

use crate::util::*;

#[test]
fn datasets_says_what_it_found_and_why() {
    let o = curate_out(&["datasets", "--input", fixture("synth").to_str().unwrap()]);
    assert_eq!(code(&o), 0);
    let out = text(&o.stdout);
    assert!(out.contains("synth") && out.contains("6 panorama(s) in    3 scene(s)"), "{out}");
    assert!(out.contains("because: synth: synth.json"), "{out}");
}

#[test]
fn other_2_to_1_sizes_bit_depths_and_grey_images_are_accepted_and_others_refused() {
    let t = tmp();
    let input = t.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    // 16-bit grey, 2048×1024: resized to the working size.
    let g16 = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(2048, 1024, |x, y| {
        image::Luma([((x + y) * 16) as u16])
    });
    g16.save(input.join("grey16.png")).unwrap();
    // 8-bit RGB 512×256: enlarged.
    image::RgbImage::from_pixel(512, 256, image::Rgb([10, 20, 30]))
        .save(input.join("small.png"))
        .unwrap();
    // 4:3 photo: skipped with a reason.
    image::RgbImage::new(400, 300).save(input.join("photo.jpg")).unwrap();
    let o = curate_out(&["datasets", "--input", input.to_str().unwrap()]);
    assert!(text(&o.stdout).contains("400x300 is not 2:1"), "{}", text(&o.stdout));
    let w = t.path().join("W");
    let o = curate_out(&[
        "run",
        "--only",
        "project",
        "--input",
        input.to_str().unwrap(),
        "--out",
        w.to_str().unwrap(),
    ]);
    assert_eq!(code(&o), 0);
    for name in ["grey16", "small"] {
        let rec = json(&w.join(format!("work/folder/root/{name}/project/stage.json")));
        assert_eq!(rec["status"], "done", "{name}");
    }
    let rec = json(&w.join("work/folder/root/grey16/project/stage.json"));
    assert_eq!(rec["stats"]["source_width"], 2048);
}

#[test]
fn names_from_the_input_never_escape_the_work_directory() {
    let t = tmp();
    let input = t.path().join("in");
    let odd = input.join("Scène #1 (copy)");
    std::fs::create_dir_all(&odd).unwrap();
    std::fs::copy(fixture("synth/scene_0000/pano_00/rgb.jpg"), odd.join("a b;c.jpg")).unwrap();
    let w = t.path().join("W");
    assert_eq!(
        code(&curate_out(&[
            "run",
            "--only",
            "project",
            "--input",
            input.to_str().unwrap(),
            "--out",
            w.to_str().unwrap()
        ])),
        0
    );
    let files = tree(&w);
    assert!(
        files.keys().any(|k| k.starts_with("work/folder/Scène__1__copy_/a_b_c/project/")),
        "{:?}",
        files.keys().take(5).collect::<Vec<_>>()
    );
    // Nothing outside --out.
    let outside: Vec<_> =
        std::fs::read_dir(t.path()).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(outside.len(), 2, "{outside:?}");
}

#[test]
fn the_committed_synthetic_fixtures_are_what_curate_synth_writes() {
    let t = tmp();
    let out = t.path().join("S");
    let o = curate_out(&[
        "synth",
        "--out",
        out.to_str().unwrap(),
        "--scenes",
        "3",
        "--panos",
        "2",
        "--seed",
        "7",
    ]);
    assert_eq!(code(&o), 0);
    let (a, b) = (tree(&fixture("synth")), tree(&out));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(
            b[k] == *v,
            "fixtures/synth/{k} differs from a fresh `curate synth` (run `make fixtures`)"
        );
    }
}

#[test]
fn the_committed_fixture_models_are_what_the_generator_script_writes() {
    let t = tmp();
    let o = run(python()
        .current_dir(root())
        .arg("tools/fixtures/make_models.py")
        .arg("--out")
        .arg(t.path()));
    assert!(o.status.success());
    let (a, b) = (tree(&fixture("models")), tree(t.path()));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(
            b[k] == *v,
            "fixtures/models/{k} differs from tools/fixtures/make_models.py output (run `make fixtures`)"
        );
    }
}
