//! Shape–label matching on the ERP (docs/curation.md, "Stage `match`"): crop regions splatted onto the
//! panorama, merged across crops where they agree, IoU affinity against SAM masks, the
//! strict τ test, and composition. Pure functions over bitsets; no files.

use crate::masks::{BitMask, Extent};

/// One crop region `r̃_i` on the ERP.
#[derive(Debug, Clone)]
pub struct SplatRegion {
    /// Crop index.
    pub crop: usize,
    /// Region id within the crop.
    pub region: u32,
    /// Class id.
    pub class: u32,
    /// ERP pixels.
    pub mask: BitMask,
}

/// A merged region `R_j`: same-class splats of several crops.
#[derive(Debug, Clone)]
pub struct MergedRegion {
    /// Class id.
    pub class: u32,
    /// Members, indices into the splat list.
    pub members: Vec<usize>,
    /// Union of the members.
    pub mask: BitMask,
    /// Union of the members' crop footprints.
    pub footprint: BitMask,
    /// Where `mask` has pixels.
    pub mask_extent: Option<Extent>,
    /// Where `footprint` has pixels.
    pub footprint_extent: Option<Extent>,
}

/// Merges same-class regions of different crops whose splats agree inside their shared
/// footprint — overlap / the smaller one's part in the shared footprint ≥ `min_overlap` —
/// repeatedly, on the merged groups, until nothing merges.
pub fn merge_regions(
    splats: &[SplatRegion],
    footprints: &[BitMask],
    footprint_extents: &[Option<Extent>],
    min_overlap: f64,
) -> Vec<MergedRegion> {
    let mut groups: Vec<MergedRegion> = splats
        .iter()
        .enumerate()
        .map(|(i, s)| MergedRegion {
            class: s.class,
            members: vec![i],
            mask: s.mask.clone(),
            footprint: footprints[s.crop].clone(),
            mask_extent: s.mask.extent(),
            footprint_extent: footprint_extents[s.crop],
        })
        .collect();
    loop {
        let mut merged_any = false;
        let mut i = 0;
        while i < groups.len() {
            let mut j = i + 1;
            while j < groups.len() {
                if groups[i].class == groups[j].class && agree(&groups[i], &groups[j], min_overlap)
                {
                    let g = groups.remove(j);
                    let a = &mut groups[i];
                    a.mask.union_with(&g.mask);
                    a.footprint.union_with(&g.footprint);
                    a.mask_extent = Extent::union(a.mask_extent, g.mask_extent);
                    a.footprint_extent = Extent::union(a.footprint_extent, g.footprint_extent);
                    a.members.extend(g.members);
                    a.members.sort_unstable();
                    merged_any = true;
                } else {
                    j += 1;
                }
            }
            i += 1;
        }
        if !merged_any {
            break;
        }
    }
    groups
}

fn agree(a: &MergedRegion, b: &MergedRegion, min_overlap: f64) -> bool {
    // The parts of each inside the other's footprint are what both crops could see.
    let a_in_shared = a.mask.intersection_within(a.mask_extent, &b.footprint, b.footprint_extent);
    let b_in_shared = b.mask.intersection_within(b.mask_extent, &a.footprint, a.footprint_extent);
    let smaller = a_in_shared.min(b_in_shared);
    if smaller == 0 {
        return false;
    }
    let both = a.mask.intersection_within(a.mask_extent, &b.mask, b.mask_extent);
    both as f64 / smaller as f64 >= min_overlap
}

/// The best and second-best class of one mask.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskMatch {
    /// Class of the best valid match (IoU > τ), or `None`.
    pub label: Option<u32>,
    /// Best IoU over all regions (valid or not).
    pub best_iou: f64,
    /// Regions (indices into the affinity columns) whose IoU is the best valid one's class.
    pub matched: Vec<usize>,
    /// Best IoU of any other class, and that class.
    pub second: Option<(u32, f64)>,
}

/// Matches every mask against every region: `iou[k][j]` affinities, classes of the regions,
/// threshold τ (strictly greater).
pub fn assign(iou: &[Vec<f64>], classes: &[u32], tau: f64) -> Vec<MaskMatch> {
    iou.iter()
        .map(|row| {
            let mut best: Option<(usize, f64)> = None;
            for (j, &a) in row.iter().enumerate() {
                if best.is_none_or(|(_, b)| a > b) {
                    best = Some((j, a));
                }
            }
            let best_iou = best.map_or(0.0, |b| b.1);
            let label = best.filter(|&(_, a)| a > tau).map(|(j, _)| classes[j]);
            let matched = match label {
                Some(c) => (0..row.len()).filter(|&j| classes[j] == c && row[j] > tau).collect(),
                None => Vec::new(),
            };
            let best_class = best.map(|(j, _)| classes[j]);
            let mut second: Option<(u32, f64)> = None;
            for (j, &a) in row.iter().enumerate() {
                if Some(classes[j]) != best_class && second.is_none_or(|(_, b)| a > b) {
                    second = Some((classes[j], a));
                }
            }
            MaskMatch { label, best_iou, matched, second: second.filter(|s| s.1 > 0.0) }
        })
        .collect()
}

/// Paints labelled masks from largest to smallest (smaller on top); returns the class map
/// (255 = no labelled mask) and the instance map (mask index + 1, 0 = none).
pub fn compose(
    masks: &[&BitMask],
    labels: &[Option<u32>],
    width: u32,
    height: u32,
) -> (Vec<u8>, Vec<u16>) {
    let mut order: Vec<usize> = (0..masks.len()).filter(|&k| labels[k].is_some()).collect();
    // Largest first; equal areas keep file order, so the result never depends on timing.
    order.sort_by(|&a, &b| masks[b].area().cmp(&masks[a].area()).then(a.cmp(&b)));
    let mut class = vec![255u8; width as usize * height as usize];
    let mut inst = vec![0u16; width as usize * height as usize];
    for k in order {
        let c = labels[k].unwrap_or(255).min(255) as u8;
        for (x, y) in masks[k].pixels() {
            let i = (y * width + x) as usize;
            class[i] = c;
            inst[i] = (k + 1).min(u16::MAX as usize) as u16;
        }
    }
    (class, inst)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(w: u32, h: u32, x0: u32, x1: u32, y0: u32, y1: u32) -> BitMask {
        let mut m = BitMask::new(w, h);
        for y in y0..y1 {
            for x in x0..x1 {
                m.set(x, y);
            }
        }
        m
    }

    #[test]
    fn regions_merge_where_they_agree_in_the_shared_footprint_and_transitively() {
        let (w, h) = (30, 4);
        // Three crops side by side, overlapping by 5 columns.
        let fps = vec![rect(w, h, 0, 12, 0, 4), rect(w, h, 7, 22, 0, 4), rect(w, h, 17, 30, 0, 4)];
        let splats = vec![
            SplatRegion { crop: 0, region: 1, class: 0, mask: rect(w, h, 0, 12, 0, 4) },
            SplatRegion { crop: 1, region: 1, class: 0, mask: rect(w, h, 7, 22, 0, 4) },
            SplatRegion { crop: 2, region: 1, class: 0, mask: rect(w, h, 17, 30, 0, 4) },
            // Same class, but disagrees in the shared footprint (covers only 1 of its 5 columns).
            SplatRegion { crop: 2, region: 2, class: 5, mask: rect(w, h, 17, 18, 0, 1) },
            SplatRegion { crop: 1, region: 2, class: 5, mask: rect(w, h, 19, 22, 2, 4) },
        ];
        let extents: Vec<Option<Extent>> = fps.iter().map(BitMask::extent).collect();
        let merged = merge_regions(&splats, &fps, &extents, 0.5);
        let wall = merged.iter().find(|m| m.class == 0).unwrap();
        assert_eq!(wall.members, vec![0, 1, 2], "0–1 and 1–2 agree, so 0–2 merge transitively");
        assert_eq!(wall.mask.area(), 120);
        assert_eq!(
            merged.iter().filter(|m| m.class == 5).count(),
            2,
            "disjoint same-class splats stay apart"
        );
    }

    #[test]
    fn the_threshold_is_strict_and_the_best_valid_match_wins() {
        let iou = vec![vec![0.7, 0.2], vec![0.71, 0.75], vec![0.1, 0.0]];
        let m = assign(&iou, &[3, 4], 0.7);
        assert_eq!(m[0].label, None, "0.7 is not > 0.7");
        assert_eq!(m[0].second, Some((4, 0.2)));
        assert_eq!(m[1].label, Some(4));
        assert_eq!(m[1].second, Some((3, 0.71)));
        assert_eq!(m[2].label, None);
        assert_eq!(m[2].best_iou, 0.1);
    }

    #[test]
    fn smaller_masks_are_painted_on_top() {
        let (w, h) = (10, 1);
        let big = rect(w, h, 0, 10, 0, 1);
        let small = rect(w, h, 3, 5, 0, 1);
        let none = rect(w, h, 8, 10, 0, 1);
        let (class, inst) = compose(&[&small, &big, &none], &[Some(7), Some(2), None], w, h);
        assert_eq!(class, vec![2, 2, 2, 7, 7, 2, 2, 2, 2, 2]);
        assert_eq!(inst[3], 1);
        assert_eq!(inst[0], 2);
        let (class, _) = compose(&[&small], &[None], w, h);
        assert!(class.iter().all(|&c| c == 255));
    }
}
