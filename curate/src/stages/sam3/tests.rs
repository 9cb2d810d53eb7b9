//! Unit tests of the `sam3` stage.

use super::*;

fn mask(w: u32, h: u32, cols: std::ops::Range<u32>, rows: std::ops::Range<u32>) -> BitMask {
    let mut m = BitMask::new(w, h);
    for y in rows {
        for x in cols.clone() {
            m.set(x % w, y);
        }
    }
    m
}

fn gm(m: BitMask, iou: f32) -> GeneratedMask {
    GeneratedMask {
        mask: m,
        predicted_iou: iou,
        stability_score: 0.99,
        point: [0.0, 0.0],
        crop_box: [0, 0, 64, 32],
    }
}

#[test]
fn an_object_across_the_seam_becomes_one_mask() {
    let (w, h) = (64, 32);
    // A sofa spanning columns 58..70 (wrapping to 6): two pieces in the direct pass.
    let direct = vec![
        gm(mask(w, h, 58..64, 10..20), 0.9),
        gm(mask(w, h, 0..6, 10..20), 0.92),
        gm(mask(w, h, 20..30, 5..9), 0.95),
    ];
    // The rolled pass sees it whole (and the other object too, a duplicate).
    let rolled = vec![gm(mask(w, h, 58..70, 10..20), 0.93), gm(mask(w, h, 20..30, 5..9), 0.94)];
    let merged = merge_seam(direct, rolled, w, 0.7);
    assert_eq!(merged.len(), 2, "{merged:?}");
    let seam: Vec<_> = merged.iter().filter(|m| m.seam).collect();
    assert_eq!(seam.len(), 1);
    assert_eq!(seam[0].mask.mask.area(), 12 * 10);
    assert!(merged.iter().any(|m| !m.seam && m.mask.mask.area() == 40));
}

#[test]
fn a_mask_touching_one_border_without_a_seam_twin_is_kept() {
    let (w, h) = (64, 32);
    let direct = vec![gm(mask(w, h, 0..8, 0..5), 0.9)];
    let merged = merge_seam(direct, vec![gm(mask(w, h, 0..8, 0..5), 0.9)], w, 0.7);
    assert_eq!(merged.len(), 1);
    assert!(!merged[0].seam);
}

#[test]
fn rolling_left_then_masks_back_round_trips() {
    let mut img = Rgb8::filled(8, 2, [0; 3]);
    img.set_pixel(1, 0, [9, 9, 9]);
    let r = roll_left(&img, 4);
    assert_eq!(r.pixel(5, 0), [9, 9, 9]);
    let mut m = BitMask::new(8, 2);
    m.set(5, 0);
    assert!(m.rolled(4).get(1, 0));
}
