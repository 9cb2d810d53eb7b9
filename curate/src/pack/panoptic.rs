//! COCO panoptic segments from a semantic map and its instance map: segment ids 1.. per
//! image in raster order of first appearance, stored as RGB with COCO's `rgb2id`
//! (`id = R + 256·G + 65536·B`), void 0; one segment per instance of a thing class, one per
//! stuff class; `segments_info` with id, category_id, area, bbox and iscrowd.
//!
//! COCO reserves category id 0 for void (detectron2's `prepare_panoptic_fpn.py` maps 0 to
//! 255; panopticapi's `panoptic2semantic_segmentation` writes void as 0), so a COCO
//! category id is the class id + [`COCO_ID_OFFSET`]: no real class is 0 in a COCO file,
//! while the semantic PNGs keep the class ids.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::vocab::Vocabulary;

/// COCO category id = class id + this (0 is COCO's void).
pub const COCO_ID_OFFSET: usize = 1;

/// The COCO category id of class `id`.
pub fn coco_id(class: usize) -> usize {
    class + COCO_ID_OFFSET
}

/// Which classes are stuff (`isthing = 0`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StuffClasses {
    stuff: Vec<bool>,
}

/// The built-in stuff list of the ScanNet++ top-100 vocabulary (with its rationale).
pub const BUILTIN_STUFF: &str = include_str!("../../../configs/vocab/scannetpp_top100_stuff.txt");

impl StuffClasses {
    /// Reads a stuff list (one class name per line, `#` comments). With `strict`, every
    /// name must be a class of `vocab` (a typo must not silently make a class a thing);
    /// the built-in list is read leniently against a custom vocabulary.
    pub fn parse(text: &str, vocab: &Vocabulary, strict: bool) -> Result<Self, String> {
        let mut stuff = vec![false; vocab.len()];
        for line in text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')) {
            match vocab.id(line) {
                Some(id) => stuff[id] = true,
                None if strict => {
                    return Err(format!("`{line}` is not a class of the vocabulary"));
                }
                None => {}
            }
        }
        Ok(Self { stuff })
    }

    /// Whether class `id` is a thing.
    pub fn is_thing(&self, id: usize) -> bool {
        !self.stuff.get(id).copied().unwrap_or(false)
    }

    /// Class id → panoptic-FPN "separated" semantic id, as detectron2's
    /// `datasets/prepare_panoptic_fpn.py` (@ 02b5c4e2, `separate_coco_semantic_from_panoptic`)
    /// writes it: every thing 0, the stuff classes 1, 2, … in category order, void 255.
    /// `None` when there are more than 254 stuff classes (its own assertion).
    pub fn separated_lut(&self, classes: usize) -> Option<[u8; 256]> {
        let mut lut = [255u8; 256];
        let mut next = 1usize;
        for (c, slot) in lut.iter_mut().enumerate().take(classes.min(255)) {
            if self.is_thing(c) {
                *slot = 0;
            } else {
                *slot = u8::try_from(next).ok().filter(|&v| v != 255)?;
                next += 1;
            }
        }
        Some(lut)
    }

    #[cfg(test)]
    /// The stuff class ids in category order (`stuff_classes[1..]` of the separated metadata).
    pub fn stuff_ids(&self, classes: usize) -> Vec<usize> {
        (0..classes).filter(|&c| !self.is_thing(c)).collect()
    }
}

/// One entry of `segments_info`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SegmentInfo {
    /// The segment id (`rgb2id` of its PNG colour).
    pub id: u32,
    /// The COCO category id ([`coco_id`] of the class id).
    pub category_id: usize,
    /// Pixels.
    pub area: u64,
    /// `[x, y, width, height]` of its pixels.
    pub bbox: [u32; 4],
    /// 1 for thing pixels without an instance (a region of the class, not one object).
    pub iscrowd: u8,
}

/// A panorama's panoptic PNG (RGB, row-major) and its segments.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Panoptic {
    /// `rgb2id` colours, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// Its segments, in id order.
    pub segments: Vec<SegmentInfo>,
}

/// Builds the segments of a `width × height` map: `sem` class ids (255 = void), `inst`
/// instance ids (0 = none).
pub fn segments(sem: &[u8], inst: &[u16], width: u32, stuff: &StuffClasses) -> Panoptic {
    let mut ids: BTreeMap<(u8, u16), u32> = BTreeMap::new();
    let mut boxes: Vec<(u8, bool, u64, [u32; 4])> = Vec::new(); // class, crowd, area, x0 y0 x1 y1
    let mut rgb = vec![0u8; sem.len() * 3];
    for (i, (&c, &k)) in sem.iter().zip(inst).enumerate() {
        if c == 255 {
            continue;
        }
        let thing = stuff.is_thing(c as usize);
        // Stuff: one segment per class; things: one per instance (0: the class's pixels
        // that no instance holds).
        let key = (c, if thing { k } else { 0 });
        let next = boxes.len() as u32 + 1;
        let id = *ids.entry(key).or_insert(next);
        let (x, y) = (i as u32 % width, i as u32 / width);
        if id == next {
            boxes.push((c, thing && k == 0, 0, [x, y, x, y]));
        }
        let b = &mut boxes[id as usize - 1];
        b.2 += 1;
        b.3 = [b.3[0].min(x), b.3[1].min(y), b.3[2].max(x), b.3[3].max(y)];
        rgb[i * 3] = (id & 0xFF) as u8;
        rgb[i * 3 + 1] = ((id >> 8) & 0xFF) as u8;
        rgb[i * 3 + 2] = ((id >> 16) & 0xFF) as u8;
    }
    let segments = boxes
        .into_iter()
        .enumerate()
        .map(|(i, (c, crowd, area, [x0, y0, x1, y1]))| SegmentInfo {
            id: i as u32 + 1,
            category_id: coco_id(c as usize),
            area,
            bbox: [x0, y0, x1 - x0 + 1, y1 - y0 + 1],
            iscrowd: u8::from(crowd),
        })
        .collect();
    Panoptic { rgb, segments }
}

/// COCO's run-length encoding of a `width × height` mask: runs in column-major order,
/// starting with a (possibly empty) run of 0s, ending at the last pixel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Rle {
    /// `[height, width]`.
    pub size: [u32; 2],
    /// The runs in COCO's compressed string form (pycocotools' `counts` after `encode`).
    pub counts: String,
}

/// The RLE of every segment of `p` whose id is in `wanted`, in `wanted`'s order.
pub fn segment_rles(p: &Panoptic, width: u32, height: u32, wanted: &[u32]) -> Vec<Rle> {
    let (w, h) = (width as usize, height as usize);
    // Per segment: its runs so far and the column-major position where its last 1-run ends.
    let mut slot = vec![usize::MAX; p.segments.len() + 1];
    for (k, &id) in wanted.iter().enumerate() {
        slot[id as usize] = k;
    }
    let mut runs: Vec<(Vec<u32>, usize)> = vec![(Vec::new(), 0); wanted.len()];
    for x in 0..w {
        for y in 0..h {
            let i = (y * w + x) * 3;
            let id = usize::from(p.rgb[i])
                | (usize::from(p.rgb[i + 1]) << 8)
                | (usize::from(p.rgb[i + 2]) << 16);
            let k = slot.get(id).copied().unwrap_or(usize::MAX);
            if id == 0 || k == usize::MAX {
                continue;
            }
            let pos = x * h + y;
            let (counts, end) = &mut runs[k];
            if let (true, Some(last)) = (*end == pos, counts.last_mut()) {
                *last += 1;
            } else {
                counts.push((pos - *end) as u32);
                counts.push(1);
            }
            *end = pos + 1;
        }
    }
    runs.into_iter()
        .map(|(mut counts, end)| {
            if counts.is_empty() || end < w * h {
                counts.push((w * h - end) as u32);
            }
            Rle { size: [height, width], counts: rle_string(&counts) }
        })
        .collect()
}

/// COCO's compressed RLE string (`rleToString` of the COCO mask API): each count, minus the
/// count two before it from the fourth on, in 5-bit groups with a continuation bit, + 48.
pub fn rle_string(counts: &[u32]) -> String {
    let mut out = String::new();
    for (i, &c) in counts.iter().enumerate() {
        let mut x = i64::from(c);
        if i > 2 {
            x -= i64::from(counts[i - 2]);
        }
        loop {
            let mut b = x & 0x1f;
            x >>= 5;
            let more = if b & 0x10 != 0 { x != -1 } else { x != 0 };
            if more {
                b |= 0x20;
            }
            out.push(char::from((b + 48) as u8));
            if !more {
                break;
            }
        }
    }
    out
}

/// One entry of `categories`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Category {
    /// The COCO category id: the class id (the semantic label value) + [`COCO_ID_OFFSET`].
    pub id: usize,
    /// Its name.
    pub name: String,
    /// `thing` or `stuff`.
    pub supercategory: &'static str,
    /// 1 for things, 0 for stuff.
    pub isthing: u8,
    /// Its colour in `classes.json`.
    pub color: [u8; 3],
}

/// Every class of `vocab` as a COCO panoptic category.
pub fn categories(vocab: &Vocabulary, stuff: &StuffClasses) -> Vec<Category> {
    vocab
        .names()
        .iter()
        .enumerate()
        .map(|(id, name)| {
            let thing = stuff.is_thing(id);
            Category {
                id: coco_id(id),
                name: name.clone(),
                supercategory: if thing { "thing" } else { "stuff" },
                isthing: u8::from(thing),
                color: crate::stages::export::class_color(id),
            }
        })
        .collect()
}

/// A class of a coco-panoptic pack's `classes.json`: the semantic id with its COCO
/// category id beside it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct PackClass {
    /// The class id (the semantic PNG value).
    pub id: usize,
    /// Its name.
    pub name: String,
    /// Its colour.
    pub color: [u8; 3],
    /// Its COCO category id (`id` + [`COCO_ID_OFFSET`]).
    pub coco_id: usize,
    /// 1 for things, 0 for stuff.
    pub isthing: u8,
}

/// The classes of a coco-panoptic pack, with their COCO ids.
pub fn pack_classes(vocab: &Vocabulary, stuff: &StuffClasses) -> Vec<PackClass> {
    categories(vocab, stuff)
        .into_iter()
        .enumerate()
        .map(|(id, c)| PackClass {
            id,
            name: c.name,
            color: c.color,
            coco_id: c.id,
            isthing: c.isthing,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_separated_map_puts_things_at_0_and_numbers_stuff_from_1() {
        let v = Vocabulary::builtin();
        // wall (0), ceiling (1), floor (2) stuff; door (4) a thing.
        let stuff = StuffClasses::parse("wall\nceiling\nfloor\n", &v, true).unwrap();
        let lut = stuff.separated_lut(v.len()).unwrap();
        assert_eq!((lut[0], lut[1], lut[2], lut[3], lut[4], lut[255]), (1, 2, 3, 0, 0, 255));
        assert_eq!(stuff.stuff_ids(v.len()), vec![0, 1, 2]);
        assert!(lut[v.len()..].iter().all(|&x| x == 255));
    }

    #[test]
    fn stuff_merges_things_stay_instances_and_ids_follow_raster_order() {
        let v = Vocabulary::builtin();
        let stuff = StuffClasses::parse(BUILTIN_STUFF, &v, true).unwrap();
        assert!(!stuff.is_thing(0) && !stuff.is_thing(2) && stuff.is_thing(4), "wall, floor, door");
        // 4×2: two wall masks (instances 1, 2) → one wall segment; two doors → two.
        let sem = [0, 0, 4, 4, 0, 255, 4, 4];
        let inst = [1, 2, 3, 3, 2, 0, 5, 0];
        let p = segments(&sem, &inst, 4, &stuff);
        let got: Vec<(u32, usize, u64, [u32; 4], u8)> =
            p.segments.iter().map(|s| (s.id, s.category_id, s.area, s.bbox, s.iscrowd)).collect();
        assert_eq!(
            got,
            vec![
                (1, 1, 3, [0, 0, 2, 2], 0),
                (2, 5, 2, [2, 0, 2, 1], 0),
                (3, 5, 1, [2, 1, 1, 1], 0),
                (4, 5, 1, [3, 1, 1, 1], 1),
            ]
        );
        let id_at = |i: usize| {
            p.rgb[i * 3] as u32 + 256 * p.rgb[i * 3 + 1] as u32 + 65536 * p.rgb[i * 3 + 2] as u32
        };
        assert_eq!((0..8).map(id_at).collect::<Vec<_>>(), vec![1, 1, 2, 2, 1, 0, 3, 4]);
        assert!(StuffClasses::parse("wal\n", &v, true).unwrap_err().contains("wal"));
        // Column-major runs of door instance 3 (ids 2: (2,0),(3,0)) and the crowd (4: (3,1)):
        // pixels 4 and 6 for id 2 → runs [4, 1, 1, 1, 1]; id 4 at pixel 7 → [7, 1].
        let rles = segment_rles(&p, 4, 2, &[2, 4]);
        assert_eq!(rles[0].size, [2, 4]);
        assert_eq!(rles[0].counts, rle_string(&[4, 1, 1, 1, 1]));
        assert_eq!(rles[1].counts, rle_string(&[7, 1]));
        // No real class is COCO's void 0: wall (class 0) is category 1.
        let cats = categories(&v, &stuff);
        assert_eq!((cats[0].id, cats[0].name.as_str(), cats[0].isthing), (1, "wall", 0));
        assert!(cats.iter().enumerate().all(|(i, c)| c.id == i + 1));
    }
}
