//! Discovery tests: the layouts, their order, poses and geometry.

use super::geometry::{DepthError, PixelConvention};
use super::*;

/// A file whose first bytes say what it is (images: the JPEG or PNG signature).
fn touch(root: &Path, rel: &str) {
    let p = root.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    let bytes: &[u8] = if rel.ends_with(".jpg") {
        b"\xff\xd8\xff\xe0"
    } else if rel.ends_with(".png") {
        b"\x89PNG\r\n\x1a\n"
    } else {
        b""
    };
    std::fs::write(p, bytes).unwrap();
}

fn png(root: &Path, rel: &str, w: u32, h: u32) {
    let p = root.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    image::RgbImage::new(w, h).save(p).unwrap();
}

#[test]
fn realsee3d_uses_viewpoints_txt_order_and_ignores_depth() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    for vp in ["1757748477", "1757748400"] {
        touch(r, &format!("real_world_data/scene_00008/viewpoints/{vp}/panoImage_1600.jpg"));
        touch(r, &format!("real_world_data/scene_00008/viewpoints/{vp}/depth_image.png"));
    }
    std::fs::write(
        r.join("real_world_data/scene_00008/viewpoints.txt"),
        "1757748477\n1757748400\n",
    )
    .unwrap();
    let disc = discover(r, None).unwrap();
    assert_eq!(disc.found.len(), 1);
    let ids: Vec<_> = disc.records.iter().map(|x| x.image_id.as_str()).collect();
    assert_eq!(ids, ["1757748477", "1757748400"]);
    assert_eq!(disc.records[0].scene_id, "scene_00008");
}

#[test]
fn poses_come_as_the_dataset_gives_them_and_absent_ones_change_nothing() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    let vp = "real_world_data/scene_00008/viewpoints";
    touch(r, &format!("{vp}/1/panoImage_1600.jpg"));
    touch(r, &format!("{vp}/2/panoImage_1600.jpg"));
    std::fs::write(
        r.join(format!("{vp}/1/extrinsics.txt")),
        "1 0 0 1.5\n0 1 0 0.25\n0 0 1 1.6\n0 0 0 1\n",
    )
    .unwrap();
    std::fs::write(r.join(format!("{vp}/2/extrinsics.txt")), "1 0 0\n").unwrap();
    let disc = discover(r, None).unwrap();
    let pose = disc.records[0].pose.as_ref().unwrap();
    assert_eq!(pose.frame, PoseFrame::CameraToWorld);
    assert_eq!(pose.matrix[0], vec![1.0, 0.0, 0.0, 1.5]);
    assert_eq!(pose.location, Some([1.5, 0.25, 1.6]));
    assert_eq!(pose.file, format!("{vp}/1/extrinsics.txt"));
    // A broken pose file keeps the panorama, without a pose, and says so.
    assert!(disc.records[1].pose.is_none());
    assert!(disc.skipped.iter().any(|s| s.reason.contains("pose file not readable")));
    // A record without a pose serialises as before (item.json unchanged).
    let mut rec = disc.records[1].clone();
    rec.pose = None;
    let text = serde_json::to_string(&rec).unwrap();
    assert!(!text.contains("pose"), "{text}");
}

#[test]
fn omniscenes_sorts_frames_numerically() {
    let d = tempfile::tempdir().unwrap();
    for n in [10, 2, 1] {
        touch(
            d.path(),
            &format!("omniscenes/change_handheld_pano/handheld_pyebaekRoom_1_scene_2/seq_{n}.jpg"),
        );
    }
    let disc = discover(d.path(), None).unwrap();
    let ids: Vec<_> = disc.records.iter().map(|x| x.image_id.as_str()).collect();
    assert_eq!(ids, ["seq_1", "seq_2", "seq_10"]);
    assert_eq!(disc.records[0].scene_id, "handheld_pyebaekRoom_1_scene_2");
}

#[test]
fn stanford_pairs_rgb_with_semantic() {
    let d = tempfile::tempdir().unwrap();
    let base = "camera_0a70_office_12_frame_equirectangular_domain_";
    touch(d.path(), &format!("area_1/pano/rgb/{base}rgb.png"));
    touch(d.path(), &format!("area_1/pano/semantic/{base}semantic.png"));
    touch(d.path(), &format!("area_1/pano/semantic_pretty/{base}semantic_pretty.png"));
    let disc = discover(d.path(), None).unwrap();
    assert_eq!(disc.records.len(), 1);
    let rec = &disc.records[0];
    assert_eq!(rec.scene_id, "area_1");
    assert_eq!(rec.image_id, "camera_0a70_office_12_frame_equirectangular_domain");
    assert!(rec.gt_label.as_ref().unwrap().ends_with(format!("{base}semantic.png")));
}

#[test]
fn a_plain_folder_keeps_2_to_1_images_and_says_why_others_are_skipped() {
    let d = tempfile::tempdir().unwrap();
    png(d.path(), "a/pano1.png", 64, 32);
    png(d.path(), "a/photo.png", 64, 48);
    png(d.path(), "depth/pano1.png", 64, 32);
    let disc = discover(d.path(), None).unwrap();
    assert_eq!(disc.records.len(), 1);
    assert_eq!(disc.records[0].scene_id, "a");
    assert_eq!(disc.skipped.len(), 2);
    assert!(disc.skipped.iter().any(|s| s.reason.contains("not 2:1")));
}

#[test]
fn an_empty_folder_is_an_error_that_says_what_was_looked_for() {
    let d = tempfile::tempdir().unwrap();
    png(d.path(), "photo.png", 64, 48);
    let err = discover(d.path(), None).unwrap_err().to_string();
    assert!(
        err.contains("no panoramas found") && err.contains("realsee3d") && err.contains("not 2:1"),
        "{err}"
    );
}

#[test]
fn unknown_adapter_names_are_refused() {
    let d = tempfile::tempdir().unwrap();
    assert!(discover(d.path(), Some("scannet")).is_err());
}

/// One Realsee3D viewpoint with a 16×8 panorama, a depth map of `depth_w` (2 m everywhere),
/// scale 1000, an identity pose, and a mask when `mask_w` is given (left half valid).
fn realsee_vp(root: &Path, vp: &str, depth_w: u32, mask_w: Option<u32>) {
    let d = root.join(format!("scene_1/viewpoints/{vp}"));
    png(root, &format!("scene_1/viewpoints/{vp}/panoImage_1600.jpg"), 16, 8);
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(
        depth_w,
        depth_w / 2,
        image::Luma([2000]),
    )
    .save(d.join("depth_image.png"))
    .unwrap();
    std::fs::write(d.join("depth_scale.txt"), "1000\n").unwrap();
    std::fs::write(d.join("extrinsics.txt"), "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    if let Some(mw) = mask_w {
        image::GrayImage::from_fn(mw, mw / 2, |x, _| {
            image::Luma([if x < mw / 2 { 255 } else { 0 }])
        })
        .save(d.join("pano_mask.png"))
        .unwrap();
    }
}

#[test]
fn a_validity_mask_of_the_panoramas_size_masks_the_depth_and_a_mask_of_another_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    realsee_vp(r, "a", 8, Some(16));
    realsee_vp(r, "b", 16, Some(12));
    let disc = discover(r, None).unwrap();
    assert_eq!(disc.records.len(), 2);
    let a = disc.records.iter().find(|x| x.image_id == "a").unwrap();
    let g = a.geometry.as_ref().unwrap();
    assert_eq!((g.ratio, g.pixels), (2, PixelConvention::Corner));
    let depth = load_depth(a).unwrap();
    assert_eq!((depth.width, depth.height), (8, 4));
    for y in 0..4 {
        for x in 0..8 {
            let m = depth.metres[y * 8 + x];
            assert_eq!(m, if x < 4 { 2.0 } else { 0.0 }, "{x},{y}");
        }
    }
    let b = disc.records.iter().find(|x| x.image_id == "b").unwrap();
    assert!(b.geometry.is_none() && b.pose.is_some());
    assert!(
        disc.skipped.iter().any(|s| s.reason.contains("pano_mask.png is 12x6")),
        "{:?}",
        disc.skipped
    );
    // Without depth anywhere in the scene a viewpoint is simply without geometry.
    let d2 = tempfile::tempdir().unwrap();
    touch(d2.path(), "scene_1/viewpoints/c/panoImage_1600.jpg");
    let disc = discover(d2.path(), None).unwrap();
    assert!(disc.records[0].geometry.is_none() && disc.skipped.is_empty(), "{:?}", disc.skipped);
    assert!(matches!(load_depth(&disc.records[0]), Err(DepthError::Absent)));
}
