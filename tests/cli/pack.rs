//! `curate pack`: each format loaded by its framework's own reader (tools/reference/
//! pack_readers.py: Hugging Face `datasets`, panopticapi, MMSegmentation's pairing rule),
//! before and after the pack moves; splits by scene; statistics that add up; what is left
//! out; images at the label size; poses and scene ids carried along.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::util::*;

/// The fixtures through the pipeline (fixture models, no verifier, a coarse SAM3 grid).
fn pipeline(w: &Path, input: &Path, extra: &[&str]) {
    Curate::fixtures_run(input, w)
        .set("sam3.points_per_side=8")
        .set("sam3.points_per_side_y=4")
        .args(extra)
        .arg("--quiet")
        .expect(0);
}

fn pack(w: &Path, to: &Path, format: &str, extra: &[&str]) -> Curate {
    Curate::new("pack").out(w).arg("--to").arg(to).args(["--format", format]).args(extra)
}

/// Runs a reader of tools/reference/pack_readers.py; its exit code and JSON line.
fn reader(kind: &str, dir: &Path, cache: &Path) -> (i32, serde_json::Value) {
    let o = run(python()
        .arg(root().join("tools/reference/pack_readers.py"))
        .arg(kind)
        .arg(dir)
        .env("HF_DATASETS_CACHE", cache)
        .env("HF_HUB_OFFLINE", "1"));
    let line = text(&o.stdout).lines().last().unwrap_or("").to_string();
    let v = serde_json::from_str(&line).unwrap_or(serde_json::Value::Null);
    (code(&o), v)
}

fn manifest(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("manifest.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Scenes per split, from the pack's manifest.
fn scenes(dir: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut out: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for l in manifest(dir) {
        let scene =
            format!("{}/{}", l["dataset"].as_str().unwrap(), l["scene_id"].as_str().unwrap());
        out.entry(l["split"].as_str().unwrap().to_string()).or_default().insert(scene);
    }
    out
}

/// The pixel count of every label value over the pack's label PNGs, decoded here.
fn label_pixels(dir: &Path) -> (u64, BTreeMap<u8, u64>) {
    let mut total = 0;
    let mut per: BTreeMap<u8, u64> = BTreeMap::new();
    for l in manifest(dir) {
        let img = image::open(dir.join(l["label"].as_str().unwrap())).unwrap().into_luma8();
        for &v in img.as_raw() {
            *per.entry(v).or_default() += 1;
            total += 1;
        }
    }
    (total, per)
}

fn check_stats(dir: &Path) {
    let stats = json(&dir.join("stats.json"));
    let (total, per) = label_pixels(dir);
    let t = &stats["total"];
    assert_eq!(t["pixels"].as_u64(), Some(total), "stats.json counts every label pixel");
    assert_eq!(t["unlabelled_pixels"].as_u64(), per.get(&255).copied().or(Some(0)));
    let classes = t["classes"].as_array().unwrap();
    let mut sum = t["unlabelled_pixels"].as_u64().unwrap();
    for c in classes {
        let id = c["id"].as_u64().unwrap() as u8;
        assert_eq!(c["pixels"].as_u64(), Some(per.get(&id).copied().unwrap_or(0)), "class {id}");
        sum += c["pixels"].as_u64().unwrap();
    }
    assert_eq!(sum, total, "classes + unlabelled = all label pixels");
    let splits: u64 =
        stats["splits"].as_object().unwrap().values().map(|s| s["pixels"].as_u64().unwrap()).sum();
    assert_eq!(splits, total, "the splits add up to the total");
}

/// No file of the pack names a path outside it.
fn no_absolute_paths(dir: &Path, outside: &Path) {
    let needle = outside.to_string_lossy().into_owned();
    for (rel, bytes) in tree(dir) {
        if [".json", ".jsonl", ".txt", ".md"].iter().any(|e| rel.ends_with(e)) {
            assert!(!text(&bytes).contains(&needle), "{rel} names a path under {needle}");
        }
    }
}

/// COCO's category 0 is void: no class is 0 in the JSON (class id + 1, in `classes.json`
/// too); image ids are unique across the splits; the dataset's image name is a string apart.
fn coco_ids(dir: &Path) {
    let classes = json(&dir.join("classes.json"));
    for (i, c) in classes.as_array().unwrap().iter().enumerate() {
        assert_eq!((c["id"].as_u64(), c["coco_id"].as_u64()), (Some(i as u64), Some(i as u64 + 1)));
    }
    let mut ids = BTreeSet::new();
    for split in ["train", "val"] {
        let js = json(&dir.join(format!("annotations/panoptic_{split}.json")));
        let cats = js["categories"].as_array().unwrap();
        assert_eq!((&cats[0]["id"], &cats[0]["name"]), (&1.into(), &"wall".into()));
        assert!(cats.iter().all(|c| c["id"] != 0), "{split}: a category 0");
        for im in js["images"].as_array().unwrap() {
            assert!(ids.insert(im["id"].as_u64().unwrap()), "image id {} twice", im["id"]);
            assert!(im["source_image_id"].is_string() && im.get("image_id").is_none(), "{im}");
        }
        for a in js["annotations"].as_array().unwrap() {
            for s in a["segments_info"].as_array().unwrap() {
                assert!(s["category_id"].as_u64().unwrap() >= 1, "{s}");
            }
        }
    }
}

#[test]
fn pack_formats_load_in_their_own_readers_even_after_the_pack_moves() {
    let t = tmp();
    let w = t.path().join("W");
    let cache = t.path().join("hf-cache");
    pipeline(&w, &fixture("synth"), &[]);
    let formats =
        [("hf", "link", "hf"), ("mmseg", "copy", "mmseg"), ("coco-panoptic", "copy", "coco")];
    for (format, images, kind) in formats {
        let to = t.path().join("packs").join(format);
        let o = pack(&w, &to, format, &["--images", images, "--val-fraction", "0.2"]).expect(0);
        assert!(o.stderr().contains("train 2 panoramas / 1 scenes, val 4 / 2"), "{}", o.stderr());
        let (c, v) = reader(kind, &to, &cache);
        assert_eq!(c, 0, "{format}: {v}");
        if format == "coco-panoptic" {
            coco_ids(&to);
            let (c, v) = reader("detectron2", &to, &cache);
            assert_eq!(c, 0, "the card's detectron2 snippet: {v}");
            assert_eq!(v["registered"].as_object().map(|m| m.len()), Some(2), "{v}");
            // Panoptic FPN's stuff maps, one per panorama, as prepare_panoptic_fpn.py writes them.
            assert_eq!(v["separated"], 6, "{v}");
        }
        // No scene on both sides; both sides hold something at this fraction.
        let s = scenes(&to);
        assert_eq!(s.len(), 2, "{s:?}");
        assert!(s["train"].is_disjoint(&s["val"]), "a scene in both splits: {s:?}");
        check_stats(&to);
        no_absolute_paths(&to, t.path());
        // Images at the label size, one per manifest line.
        for l in manifest(&to) {
            let img = image::open(to.join(l["image"].as_str().unwrap())).unwrap();
            assert_eq!((img.width(), img.height()), (1024, 512), "{l}");
        }
    }
    // hf packed with --images link: the images are the sources' own inodes.
    {
        use std::os::unix::fs::MetadataExt;
        let l = &manifest(&t.path().join("packs/hf"))[0];
        let img = std::fs::metadata(t.path().join("packs/hf").join(l["image"].as_str().unwrap()))
            .unwrap();
        let src = format!(
            "{}/{}/rgb.jpg",
            l["scene_id"].as_str().unwrap(),
            l["image_id"].as_str().unwrap()
        );
        let src = std::fs::metadata(fixture("synth").join(src)).unwrap();
        assert_eq!((img.ino(), img.dev()), (src.ino(), src.dev()), "a hard link of the source");
    }
    // Moved elsewhere, with the work directory gone: still loadable.
    std::fs::remove_dir_all(&w).unwrap();
    let moved = t.path().join("elsewhere/deeper");
    std::fs::create_dir_all(moved.parent().unwrap()).unwrap();
    std::fs::rename(t.path().join("packs"), &moved).unwrap();
    for (format, _, kind) in formats {
        let (c, v) = reader(kind, &moved.join(format), &cache);
        assert_eq!(c, 0, "{format} after the move: {v}");
    }
    let (c, v) = reader("detectron2", &moved.join("coco-panoptic"), &cache);
    assert_eq!(c, 0, "the detectron2 snippet after the move: {v}");
    // The snippet's check can fail: the thing ids numbered among the things (door -> 1,
    // colliding with a stuff class, as the card had it) train door as another class.
    let card_path = moved.join("coco-panoptic/README.md");
    let card = std::fs::read_to_string(&card_path).unwrap();
    let good = r#"thing_dataset_id_to_contiguous_id={c["id"]: i for i, c in enumerate(cats) if c["isthing"]}"#;
    assert!(card.contains(good), "{card}");
    let bad = r#"thing_dataset_id_to_contiguous_id={c["id"]: i for i, c in enumerate(c for c in cats if c["isthing"])}"#;
    std::fs::write(&card_path, card.replace(good, bad)).unwrap();
    let (c, v) = reader("detectron2", &moved.join("coco-panoptic"), &cache);
    assert!(c != 0 && v["error"].as_str().unwrap_or_default().contains("thing contiguous"), "{v}");
    std::fs::write(&card_path, &card).unwrap();
    // A stuff map with a thing pixel turned into the first stuff class is caught.
    let stuff_dir = moved.join("coco-panoptic/annotations/panoptic_stuff_val");
    let first = std::fs::read_dir(&stuff_dir).unwrap().map(|e| e.unwrap().path()).min().unwrap();
    let saved = std::fs::read(&first).unwrap();
    let mut img = image::open(&first).unwrap().to_luma8();
    let at = img.pixels().position(|p| p.0[0] == 0).expect("a thing pixel");
    let (x, y) = (at as u32 % img.width(), at as u32 / img.width());
    img.put_pixel(x, y, image::Luma([1]));
    img.save(&first).unwrap();
    let (c, v) = reader("detectron2", &moved.join("coco-panoptic"), &cache);
    assert!(c != 0 && v["error"].as_str().unwrap_or_default().contains("stuff map differs"), "{v}");
    std::fs::write(&first, saved).unwrap();
    // Each reader fails on a broken pack: the checks can fail.
    let hf = moved.join("hf/validation/metadata.jsonl");
    let meta = std::fs::read_to_string(&hf).unwrap();
    std::fs::write(&hf, meta.lines().skip(1).map(|l| format!("{l}\n")).collect::<String>())
        .unwrap();
    let (c, v) = reader("hf", &moved.join("hf"), &cache);
    assert!(c != 0 && v["error"].as_str().unwrap().contains("rows"), "{v}");
    let ann = std::fs::read_dir(moved.join("mmseg/ann_dir/val")).unwrap().next().unwrap().unwrap();
    std::fs::remove_file(ann.path()).unwrap();
    let (c, v) = reader("mmseg", &moved.join("mmseg"), &cache);
    assert!(c != 0 && v["error"].as_str().unwrap().contains("no annotation"), "{v}");
    let jf = moved.join("coco-panoptic/annotations/panoptic_val.json");
    let original = std::fs::read(&jf).unwrap();
    let mut js: serde_json::Value = serde_json::from_slice(&original).unwrap();
    js["annotations"][0]["segments_info"].as_array_mut().unwrap().pop();
    std::fs::write(&jf, serde_json::to_vec(&js).unwrap()).unwrap();
    let (c, v) = reader("coco", &moved.join("coco-panoptic"), &cache);
    let e = v["error"].as_str().unwrap_or_default();
    assert!(c != 0 && e.contains("panopticapi") && e.contains("not presented in JSON"), "{v}");
    let mut js: serde_json::Value = serde_json::from_slice(&original).unwrap();
    let area = js["annotations"][0]["segments_info"][0]["area"].as_u64().unwrap();
    js["annotations"][0]["segments_info"][0]["area"] = (area + 1).into();
    std::fs::write(&jf, serde_json::to_vec(&js).unwrap()).unwrap();
    // panopticapi keeps the JSON's ground-truth area, so PQ against itself drops below 1.
    let (c, v) = reader("coco", &moved.join("coco-panoptic"), &cache);
    let e = v["error"].as_str().unwrap_or_default();
    assert!(c != 0 && (e.contains("PQ") || e.contains("area")), "{v}");
}

#[test]
fn pack_leaves_out_what_is_not_fresh_and_writes_images_at_the_label_size() {
    let t = tmp();
    let w = t.path().join("W");
    let cache = t.path().join("hf-cache");
    // Labels at 512×256 while the sources are 1024×512.
    pipeline(
        &w,
        &fixture("synth"),
        &["--set", "erp.width=512", "--filter", "synth/scene_000[01]/*"],
    );
    let o = pack(&w, &t.path().join("link"), "hf", &["--images", "link"]).expect(1);
    assert!(
        o.stderr().contains("synth/scene_0000/pano_00")
            && o.stderr().contains("1024x512")
            && o.stderr().contains("export.original_size = true"),
        "{}",
        o.stderr()
    );
    assert!(!t.path().join("link").exists(), "a refused pack leaves nothing");
    for (images, ext) in [("copy", "png"), ("jpeg", "jpg")] {
        let to = t.path().join(images);
        pack(&w, &to, "hf", &["--images", images, "--val-fraction", "0"]).expect(0);
        for l in manifest(&to) {
            let rel = l["image"].as_str().unwrap();
            assert!(rel.ends_with(ext), "{rel}");
            let img = image::open(to.join(rel)).unwrap();
            assert_eq!((img.width(), img.height()), (512, 256), "resized to the label size");
            assert_eq!(l["split"], "train");
        }
        // --val-fraction 0: everything in train, no validation folder, and datasets copes.
        assert!(!to.join("validation").exists());
        let (c, v) = reader("hf", &to, &cache);
        assert_eq!(
            (c, &v["splits"]),
            (0, &serde_json::json!({"train": 4, "validation": 0})),
            "{v}"
        );
    }
    // Deterministic: the same pack twice is byte-identical (the card alone says when).
    let again = t.path().join("again");
    pack(&w, &again, "hf", &["--images", "copy", "--val-fraction", "0"]).expect(0);
    let strip = |d: &Path| {
        let mut m = tree(d);
        m.remove("README.md");
        m
    };
    assert_eq!(strip(&t.path().join("copy")), strip(&again));
    // An item whose map is damaged is left out, counted in the output, the stats and the card.
    std::fs::remove_file(w.join("work/synth/scene_0000/pano_00/match/semantic_matched.png"))
        .unwrap();
    let o = pack(&w, &again, "mmseg", &["--val-fraction", "0"]).expect(0);
    assert!(o.stderr().contains("left out 1 (map not fresh: 1 × match damaged)"), "{}", o.stderr());
    assert_eq!(manifest(&again).len(), 3);
    assert_eq!(
        json(&again.join("stats.json"))["left_out"],
        serde_json::json!({"match damaged": 1})
    );
    let card = std::fs::read_to_string(again.join("README.md")).unwrap();
    assert!(card.contains("left out: 1 panorama(s)"), "{card}");
    assert!(!again.join("validation").exists(), "an earlier pack at --to is replaced whole");
    // An empty train split is refused (unless everything in validation is asked for).
    let o = pack(&w, &t.path().join("allval"), "hf", &["--val-fraction", "0.999"]).expect(1);
    assert!(
        o.stderr().contains("the train split would be empty: all 2 scene(s)"),
        "{}",
        o.stderr()
    );
    assert!(!t.path().join("allval").exists());
    pack(&w, &t.path().join("allval"), "hf", &["--val-fraction", "1"]).expect(0);
    // What cannot be served is refused with a reason.
    let o = pack(&w, &t.path().join("v"), "hf", &["--stage", "verified"]).expect(1);
    assert!(o.stderr().contains("verifier is not part"), "{}", o.stderr());
    let busy = t.path().join("busy");
    std::fs::create_dir_all(&busy).unwrap();
    std::fs::write(busy.join("notes.txt"), "mine").unwrap();
    let o = pack(&w, &busy, "hf", &[]).expect(1);
    assert!(o.stderr().contains("neither empty nor a curate pack"), "{}", o.stderr());
    assert!(busy.join("notes.txt").exists());
    // export.original_size: labels at the source size, so the sources can be linked.
    pipeline(
        &w,
        &fixture("synth"),
        &[
            "--set",
            "erp.width=512",
            "--set",
            "export.original_size=true",
            "--filter",
            "synth/scene_000[01]/*",
        ],
    );
    let to = t.path().join("linked");
    pack(&w, &to, "mmseg", &["--images", "link", "--val-fraction", "0"]).expect(0);
    for l in manifest(&to) {
        assert_eq!((l["width"].as_u64(), l["height"].as_u64()), (Some(1024), Some(512)));
        let lab = image::open(to.join(l["label"].as_str().unwrap())).unwrap();
        assert_eq!((lab.width(), lab.height()), (1024, 512));
    }
    let (c, v) = reader("mmseg", &to, &cache);
    assert_eq!(c, 0, "{v}");
}

#[test]
fn pack_carries_poses_and_scene_ids_into_the_manifests() {
    let t = tmp();
    let input = t.path().join("in");
    copy_dir(&fixture("gt/realsee3d"), &input.join("realsee3d"));
    copy_dir(&fixture("gt/stanford2d3d"), &input.join("stanford"));
    let w = t.path().join("W");
    pipeline(&w, &input, &["--set", "input.min_width=64"]);
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(w.join("labels/manifest.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    let by_id: BTreeMap<&str, &serde_json::Value> =
        lines.iter().map(|l| (l["image_id"].as_str().unwrap(), l)).collect();
    let rs = by_id["1757748400"];
    assert_eq!(rs["scene_id"], "scene_00008");
    assert_eq!(rs["pose"]["frame"], "camera_to_world");
    assert_eq!(rs["pose"]["matrix"][0], serde_json::json!([1.0, 0.0, 0.0, 2.5]));
    assert_eq!(rs["pose"]["file"], "realsee3d/scene_00008/viewpoints/1757748400/extrinsics.txt");
    let sd =
        by_id["camera_0a70cd8d4f2b48239aaa5db59719158a_office_12_frame_equirectangular_domain"];
    assert_eq!(sd["scene_id"], "area_1");
    assert_eq!(sd["pose"]["frame"], "world_to_camera");
    assert_eq!(sd["pose"]["location"], serde_json::json!([12.5, -3.25, 1.5]));
    assert_eq!(sd["pose"]["matrix"].as_array().unwrap().len(), 3, "3×4 as the dataset gives it");
    // The pack's manifest and Hugging Face metadata carry them too.
    let to = t.path().join("pack");
    pack(&w, &to, "hf", &["--val-fraction", "0"]).expect(0);
    for l in manifest(&to) {
        assert!(l["pose"]["frame"].is_string(), "{l}");
    }
    let meta = std::fs::read_to_string(to.join("train/metadata.jsonl")).unwrap();
    for line in meta.lines() {
        let row: serde_json::Value = serde_json::from_str(line).unwrap();
        let pose: serde_json::Value = serde_json::from_str(row["pose"].as_str().unwrap()).unwrap();
        assert!(pose["matrix"].is_array() && row["scene_id"].is_string(), "{row}");
    }
    let (c, v) = reader("hf", &to, &t.path().join("hf-cache"));
    assert_eq!(c, 0, "{v}");
}

#[test]
fn a_pack_inside_the_input_is_never_read_as_panoramas() {
    let t = tmp();
    let input = t.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    std::fs::copy(fixture("synth/scene_0000/pano_00/rgb.jpg"), input.join("room.jpg")).unwrap();
    let w = t.path().join("W");
    Curate::fixtures_run(&input, &w).arg("--no-sam3").arg("--quiet").expect(0);
    // An mmseg pack's images and label maps are 2:1 images the folder adapter would take.
    pack(&w, &input.join("packs/mmseg"), "mmseg", &["--val-fraction", "0"]).expect(0);
    assert!(input.join("packs/mmseg/ann_dir/train/folder__root__room.png").is_file());
    let o = Curate::new("datasets").input(&input).expect(0);
    assert!(o.stdout().contains("a curate pack"), "{}", o.stdout());
    Curate::fixtures_run(&input, &w).arg("--no-sam3").arg("--quiet").expect(0);
    let items: Vec<String> =
        tree(&w.join("work")).keys().filter(|k| k.ends_with("item.json")).cloned().collect();
    assert_eq!(items, ["folder/root/room/item.json"], "the pack's images are no items");
}

/// The shards of a parquet pack: file name → size, from the folder.
fn shard_files(dir: &Path) -> BTreeMap<String, u64> {
    std::fs::read_dir(dir.join("data"))
        .unwrap()
        .map(|e| e.unwrap())
        .map(|e| (e.file_name().to_string_lossy().into_owned(), e.metadata().unwrap().len()))
        .collect()
}

#[test]
fn hf_parquet_shards_load_in_datasets_stay_under_the_limit_and_repeat_byte_for_byte() {
    let t = tmp();
    let w = t.path().join("W");
    let cache = t.path().join("hf-cache");
    pipeline(&w, &fixture("synth"), &[]);
    let parquet = ["--shards", "parquet", "--images", "copy", "--val-fraction", "0.2"];
    let one = t.path().join("one");
    let o = pack(&w, &one, "hf", &parquet).expect(0);
    assert!(o.stderr().contains("train 2 panoramas / 1 scenes, val 4 / 2"), "{}", o.stderr());
    assert!(o.stderr().contains("parquet shards: train 1, val 1"), "{}", o.stderr());
    assert!(
        o.stderr().contains("licence not confirmed") && o.stderr().contains("license: other"),
        "the pack says the licence needs confirming: {}",
        o.stderr()
    );
    let files = shard_files(&one);
    let names: Vec<&str> = files.keys().map(String::as_str).collect();
    assert_eq!(names, ["train-00000-of-00001.parquet", "validation-00000-of-00001.parquet"]);
    assert!(!one.join("train").exists() && !one.join("validation").exists(), "no imagefolder");
    let card = std::fs::read_to_string(one.join("README.md")).unwrap();
    assert!(card.starts_with("---\n") && card.contains("path: data/validation-*"), "{card}");
    assert!(card.contains("## Licence\n\n**Not confirmed.**"), "{card}");
    check_stats_counts(&one);
    // The licence the user confirmed goes into the card, and nothing is left to confirm.
    let licensed = t.path().join("licensed");
    let o = pack(&w, &licensed, "hf", &[&parquet[..], &["--license", "cc-by-nc-4.0"]].concat())
        .expect(0);
    assert!(!o.stderr().contains("licence not confirmed"), "{}", o.stderr());
    let card = std::fs::read_to_string(licensed.join("README.md")).unwrap();
    assert!(
        card.contains("\nlicense: cc-by-nc-4.0\n") && !card.contains("Not confirmed"),
        "{card}"
    );
    std::fs::remove_dir_all(&licensed).unwrap();

    // A small limit: several shards, numbered NNNNN-of-NNNNN, none over it.
    let limit = files["validation-00000-of-00001.parquet"] / 2;
    let small = t.path().join("small");
    let size = limit.to_string();
    pack(&w, &small, "hf", &[&parquet[..], &["--shard-size", &size]].concat()).expect(0);
    let files = shard_files(&small);
    let val: Vec<&String> = files.keys().filter(|n| n.starts_with("validation-")).collect();
    assert!(val.len() >= 2, "{files:?}");
    for (i, n) in val.iter().enumerate() {
        assert_eq!(**n, format!("validation-{i:05}-of-{:05}.parquet", val.len()));
    }
    for (n, &len) in &files {
        assert!(len <= limit, "{n}: {len} bytes over the limit {limit}");
    }
    // The same pack twice: byte-identical (the card alone says when).
    let again = t.path().join("again");
    pack(&w, &again, "hf", &[&parquet[..], &["--shard-size", &size]].concat()).expect(0);
    let strip = |d: &Path| {
        let mut m = tree(d);
        m.remove("README.md");
        m
    };
    assert_eq!(strip(&small), strip(&again));

    // Moved elsewhere, the real `datasets` loads both packs (through the card and without it),
    // and a label is the work directory's, pixel for pixel.
    let moved = t.path().join("elsewhere/deeper");
    std::fs::create_dir_all(&moved).unwrap();
    for name in ["one", "small"] {
        std::fs::rename(t.path().join(name), moved.join(name)).unwrap();
        let o = run(python()
            .arg(root().join("tools/reference/pack_readers.py"))
            .args(["hf-parquet"])
            .arg(moved.join(name))
            .arg(&w)
            .env("HF_DATASETS_CACHE", &cache)
            .env("HF_HUB_OFFLINE", "1"));
        let line = text(&o.stdout).lines().last().unwrap_or("").to_string();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_default();
        assert_eq!(code(&o), 0, "{name}: {v} {}", text(&o.stderr));
        assert_eq!(v["splits"], serde_json::json!({"train": 2, "validation": 4}), "{v}");
        assert_eq!(v["compared"].as_array().map(Vec::len), Some(4), "2 splits × 2 loads: {v}");
        let rows: u64 =
            v["shards"].as_object().unwrap().values().map(|s| s["rows"].as_u64().unwrap()).sum();
        assert_eq!(rows, 6, "{v}");
        // --images copy embeds the source bytes themselves.
        let first = &v["first"]["validation"];
        let parts: Vec<&str> = first["name"].as_str().unwrap().split("__").collect();
        let src = fixture("synth").join(parts[1]).join(parts[2]).join("rgb.jpg");
        let o = run(python().arg("-c").arg(format!(
            "import hashlib; print(hashlib.sha256(open({:?}, 'rb').read()).hexdigest())",
            src.to_string_lossy()
        )));
        assert_eq!(text(&o.stdout).trim(), first["image_sha256"], "{v}");
        assert_eq!(first["path"], format!("images/{}.jpg", first["name"].as_str().unwrap()));
    }
    no_absolute_paths(&moved.join("small"), t.path());
    // The reader can fail: a shard missing.
    let last = moved.join("small/data").join(val.last().unwrap());
    std::fs::remove_file(last).unwrap();
    let (c, v) = reader("hf-parquet", &moved.join("small"), &cache);
    assert!(c != 0 && v["error"].as_str().unwrap_or_default().contains("validation: shard"), "{v}");

    // What cannot be served is refused, with nothing written.
    for (format, extra, why) in [
        ("mmseg", &["--shards", "parquet"][..], "is for --format hf"),
        ("hf", &["--shards", "parquet", "--images", "link"][..], "embeds the image bytes"),
        ("hf", &["--shards", "parquet", "--shard-size", "20KB"][..], "raise --shard-size"),
        ("hf", &["--shard-size", "1MB"][..], "--shard-size is for --shards parquet"),
        ("hf", &["--license", "mit"][..], "--license is for the Hub card"),
        ("hf", &["--shards", "parquet", "--license", "CC BY"][..], "not a licence identifier"),
    ] {
        let to = t.path().join("refused");
        let o = pack(&w, &to, format, extra).expect(1);
        assert!(o.stderr().contains(why), "{extra:?}: {}", o.stderr());
        assert!(!to.exists(), "{extra:?}: a refused pack leaves nothing");
    }
}

/// `stats.json` counts the packed items (a parquet pack has no label files to decode here).
fn check_stats_counts(dir: &Path) {
    let stats = json(&dir.join("stats.json"));
    let m = manifest(dir);
    assert_eq!(stats["total"]["items"].as_u64(), Some(m.len() as u64));
    for l in &m {
        assert!(l["shard"].as_str().unwrap().starts_with("data/"), "{l}");
        assert!(l["row"].is_u64() && l["label"].as_str().unwrap().starts_with("labels/"), "{l}");
    }
}
