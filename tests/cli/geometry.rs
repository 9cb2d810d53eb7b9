//! Depth, poses and covisibility: `curate synth --layout realsee3d`, the Realsee3D adapter's
//! checks, and the lifting of ERP pixels to world points against an independent numpy one.

use std::path::{Path, PathBuf};

use curate::api::{Record, discover, load_depth};
use projection::points_in_world_from_depth_map;

use crate::util::*;

/// `curate synth --layout realsee3d` into `dir/in`.
fn synth_realsee(dir: &Path, scenes: u32, panos: u32, width: u32) -> PathBuf {
    let input = dir.join("in");
    let o = curate_out(&[
        "synth",
        "--layout",
        "realsee3d",
        "--out",
        input.to_str().unwrap(),
        "--scenes",
        &scenes.to_string(),
        "--panos",
        &panos.to_string(),
        "--width",
        &width.to_string(),
    ]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    input
}

fn record<'a>(records: &'a [Record], scene: &str, vp: &str) -> &'a Record {
    records.iter().find(|r| r.scene_id == scene && r.image_id == vp).unwrap()
}

/// Every pixel of a viewpoint's depth map lifted to the world (curate's reading of depth and
/// pose, the dataset's pixel convention).
fn lifted(r: &Record) -> Vec<Option<[f64; 3]>> {
    let d = load_depth(r).unwrap();
    points_in_world_from_depth_map(&d.metres, d.width, d.height, &d.world_from_camera, d.pixels)
        .unwrap()
}

#[test]
fn synth_realsee3d_scenes_carry_depth_poses_covisibility_and_ground_truth() {
    let t = tmp();
    let input = synth_realsee(t.path(), 2, 3, 128);
    for f in ["viewpoints.txt", "covisibility.txt", "viewpoints/2/depth_image.png"] {
        assert!(input.join("scene_0001").join(f).is_file(), "{f}");
    }
    let disc = discover(&input, None).unwrap();
    assert_eq!(disc.records.len(), 6);
    assert!(disc.skipped.is_empty(), "{:?}", disc.skipped);
    assert_eq!(disc.found[0].dataset, "realsee3d");
    assert_eq!(disc.found[0].with_geometry, 6);
    assert_eq!(disc.found[0].with_gt, 6);
    for r in &disc.records {
        let g = r.geometry.as_ref().unwrap();
        assert_eq!((g.depth_size, g.ratio), ([128, 64], 1));
        assert_eq!(r.gt_codec.as_deref(), Some("synth"));
        let d = load_depth(r).unwrap();
        assert!(d.metres.iter().all(|&m| m > 0.3 && m < 11.0));
    }
    assert_eq!(disc.covisibility.len(), 2);
    let c = &disc.covisibility[0].matrix;
    assert_eq!(c.len(), 3);
    for (i, row) in c.iter().enumerate() {
        assert_eq!(row[i], 1.0);
        // Views of one convex-ish room see much of each other, never all (furniture).
        assert!(row.iter().enumerate().all(|(j, &v)| j == i || (0.2..1.0).contains(&v)), "{c:?}");
    }
    // The views are turned and lit differently: their poses differ in rotation.
    let a = &record(&disc.records, "scene_0000", "0").pose.as_ref().unwrap().matrix;
    let b = &record(&disc.records, "scene_0000", "1").pose.as_ref().unwrap().matrix;
    assert!((a[0][0] - b[0][0]).abs() > 1e-3);
}

#[test]
fn lifting_equals_an_independent_numpy_lifting_to_a_millimetre() {
    let t = tmp();
    let input = synth_realsee(t.path(), 1, 2, 128);
    let disc = discover(&input, None).unwrap();
    for r in &disc.records {
        let vp_dir = r.rgb.parent().unwrap();
        let out = t.path().join(format!("numpy_{}.f64", r.image_id));
        let o =
            run(python().arg(root().join("tools/reference/lift_realsee.py")).arg(vp_dir).arg(&out));
        assert_eq!(code(&o), 0, "{}", text(&o.stderr));
        let bytes = std::fs::read(&out).unwrap();
        let numpy: Vec<f64> =
            bytes.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
        let ours = lifted(r);
        assert_eq!(numpy.len(), ours.len() * 3);
        let mut worst: f64 = 0.0;
        for (k, p) in ours.iter().enumerate() {
            let q = &numpy[k * 3..k * 3 + 3];
            match p {
                None => assert!(q[0].is_nan(), "pixel {k}: numpy has a point, we have none"),
                Some(p) => {
                    for i in 0..3 {
                        worst = worst.max((p[i] - q[i]).abs());
                    }
                }
            }
        }
        assert!(worst < 1e-3, "{}: worst difference {worst} m", r.image_id);
    }
}

#[test]
fn lifted_depth_lies_on_the_rooms_true_surfaces_within_the_depth_step() {
    use curate::api::{DEPTH_SCALE, generate_scene, render_viewpoint, viewpoints};
    let t = tmp();
    let input = synth_realsee(t.path(), 1, 3, 128);
    let disc = discover(&input, None).unwrap();
    let scene = generate_scene(7, 0, 3);
    let vps = viewpoints(&scene, 7, 0);
    let (floor, ceiling) = (2u8, 1u8);
    let step = 0.5 / DEPTH_SCALE + 1e-6;
    for vp in &vps {
        let r = record(&disc.records, "scene_0000", &vp.id);
        let d = load_depth(r).unwrap();
        let pts = lifted(r);
        let view = render_viewpoint(&scene, vp, 128);
        let sem = view.maps.semantic.as_raw();
        let mut on_planes = 0;
        for (k, p) in pts.iter().enumerate() {
            let p = p.unwrap();
            // The exported world is the room with y flipped: the floor at y = 0, the
            // ceiling at y = −height. A point is off its plane by at most the depth step
            // (|ray_y| ≤ 1) and the f32 of the depth map.
            let tol = step + 1e-5 * d.metres[k] as f64;
            if sem[k] == floor && view.range_m[k] > 0.0 {
                assert!(p[1].abs() < tol, "floor point {k} at y = {}", p[1]);
                on_planes += 1;
            }
            if sem[k] == ceiling {
                assert!((p[1] + scene.room[1]).abs() < tol, "ceiling point {k} at y = {}", p[1]);
                on_planes += 1;
            }
            // Every point is where the ray met the true surface, within the step.
            let c = vp.world_from_camera().translation;
            let dist =
                ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
            assert!(
                (dist - view.range_m[k]).abs() < tol,
                "pixel {k}: {dist} vs {}",
                view.range_m[k]
            );
        }
        assert!(on_planes > 128 * 64 / 4, "{on_planes} floor and ceiling points");
    }
}

#[test]
fn the_committed_multi_view_fixture_is_what_curate_synth_writes() {
    let t = tmp();
    let out = t.path().join("S");
    let o = curate_out(&[
        "synth",
        "--layout",
        "realsee3d",
        "--out",
        out.to_str().unwrap(),
        "--scenes",
        "2",
        "--panos",
        "3",
        "--width",
        "256",
        "--seed",
        "7",
    ]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let (a, b) = (tree(&fixture("synth_realsee3d")), tree(&out));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(
            b[k] == *v,
            "fixtures/synth_realsee3d/{k} differs from a fresh `curate synth` (run `make fixtures`)"
        );
    }
}

/// A Realsee3D scene of `n` viewpoints made by `curate synth`, to break one at a time.
fn hand_made_scene(dir: &Path, n: u32) -> PathBuf {
    let input = synth_realsee(dir, 1, n, 128);
    // The dataset's own layout has no synth.json; nothing reads it for this layout anyway.
    std::fs::remove_file(input.join("synth.json")).unwrap();
    input
}

#[test]
fn bad_depth_scale_pose_and_covisibility_are_said_per_panorama_and_nothing_is_lost() {
    let t = tmp();
    let input = hand_made_scene(t.path(), 8);
    let vp = |k: u32| input.join(format!("scene_0000/viewpoints/{k}"));
    // 0: depth missing (the others have it).
    std::fs::remove_file(vp(0).join("depth_image.png")).unwrap();
    // 1: all-zero depth (found by load_depth).
    image::ImageBuffer::<image::Luma<u16>, _>::new(128, 64)
        .save(vp(1).join("depth_image.png"))
        .unwrap();
    // 2: a scale no depth map could be right with; 3: a scale 100× off (found from the pixels).
    std::fs::write(vp(2).join("depth_scale.txt"), "0.001\n").unwrap();
    std::fs::write(vp(3).join("depth_scale.txt"), "40\n").unwrap();
    // 4: a pose with a scale in it; 5: a mirrored pose.
    std::fs::write(vp(4).join("extrinsics.txt"), "2 0 0 1\n0 2 0 0\n0 0 2 0\n0 0 0 1\n").unwrap();
    std::fs::write(vp(5).join("extrinsics.txt"), "1 0 0 1\n0 -1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    // 6: a depth map of no integer fraction of the panorama's size; 7: half size, accepted.
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(100, 50, image::Luma([8000u16]))
        .save(vp(6).join("depth_image.png"))
        .unwrap();
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(64, 32, image::Luma([8000u16]))
        .save(vp(7).join("depth_image.png"))
        .unwrap();
    // Covisibility of the wrong size.
    std::fs::write(input.join("scene_0000/covisibility.txt"), "1 0.5\n0.5 1\n").unwrap();

    let disc = discover(&input, None).unwrap();
    assert_eq!(disc.records.len(), 8, "every panorama is kept");
    let reason = |k: u32| -> String {
        disc.skipped
            .iter()
            .filter(|s| s.path == vp(k))
            .map(|s| s.reason.clone())
            .collect::<Vec<_>>()
            .join(" | ")
    };
    let expect = [
        (0, "no depth_image.png"),
        (2, "depth_scale 0.001"),
        (4, "not orthonormal"),
        (5, "determinant"),
        (6, "neither the panorama's 128x64 nor an integer fraction"),
    ];
    for (k, words) in expect {
        let r = reason(k);
        assert!(r.contains(words) && r.contains("labelled without geometry"), "{k}: {r}");
        assert!(record(&disc.records, "scene_0000", &k.to_string()).geometry.is_none(), "{k}");
    }
    let rec = |k: u32| record(&disc.records, "scene_0000", &k.to_string());
    assert_eq!(rec(7).geometry.as_ref().unwrap().ratio, 2);
    assert!(load_depth(rec(7)).is_ok());
    let e = load_depth(rec(1)).unwrap_err().to_string();
    assert!(e.contains("no valid depth"), "{e}");
    let e = load_depth(rec(3)).unwrap_err().to_string();
    assert!(e.contains("median valid distance") && e.contains("depth_scale.txt"), "{e}");
    assert!(disc.covisibility.is_empty());
    assert!(
        disc.skipped.iter().any(|s| s.path.ends_with("covisibility.txt")
            && s.reason.contains("viewpoints.txt lists 8 viewpoint(s): expected 8×8")),
        "{:?}",
        disc.skipped
    );
    // The messages reach the user, and the broken panoramas are still labelled.
    let o = curate_out(&["datasets", "--input", input.to_str().unwrap()]);
    let out = text(&o.stdout);
    assert!(out.contains("8 panorama(s)") && out.contains("not orthonormal"), "{out}");
    let w = t.path().join("W");
    let o = curate_out(&[
        "run",
        "--only",
        "project",
        "--set",
        "input.min_width=128",
        "--input",
        input.to_str().unwrap(),
        "--out",
        w.to_str().unwrap(),
    ]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    for k in 0..8 {
        let rec = json(&w.join(format!("work/realsee3d/scene_0000/{k}/project/stage.json")));
        assert_eq!(rec["status"], "done", "{k}");
    }
}
