//! Stage `match`: PanSt3R's crop labels carried onto SAM3's panorama masks by shape–label
//! matching (docs/curation.md, "Stage `match`"), plus the raw splatted PanSt3R map.

pub mod core;
mod records;

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::Serialize;

use self::core::{SplatRegion, assign, compose, merge_regions};
pub use self::records::{
    INSTANCES_MATCHED, MATCHES, MaskInfo, MatchRecord, Matches, RECORD, RegionInfo,
    SEMANTIC_MATCHED, SEMANTIC_RAW, SecondBest,
};
use super::panst3r::{REGIONS, region_ids, region_map};
use super::project::CAMERAS;
use super::sam3::MASKS;
use super::sam3::decode_masks;
use super::{ItemCtx, LoadError, Recorded, StageError, StageId, StageRun, StageSpec, round6};
use crate::artifacts::IdMap;
use crate::config::{Affinity, Config, ErpConfig, MatchConfig, ProjectionConfig, RegionMode};
use crate::masks::{BitMask, Extent};
use crate::store::StageWriter;
use crate::vocab::Vocabulary;
use projection::{CropGrid, Erp, Gray8, SplatMap};

/// Component regions of every crop: the component-id maps, and each id's class.
pub type Components<'a> = (&'a [Vec<u16>], &'a [BTreeMap<u32, u32>]);

/// What decides the matching: its own keys, whether SAM3 masks exist, the grid and the
/// working size (the footprints come from them).
#[derive(Debug, Clone, Serialize)]
struct MatchParams {
    #[serde(rename = "match")]
    matching: MatchConfig,
    use_sam3: bool,
    grid: ProjectionConfig,
    erp: ErpConfig,
}

/// The `match` stage's spec.
pub fn spec(config: &Config, vocab: &Vocabulary) -> Result<StageSpec, LoadError> {
    let params = MatchParams {
        matching: config.matching.clone(),
        use_sam3: config.sam3.enabled,
        grid: config.projection.clone(),
        erp: config.erp.clone(),
    };
    let upstream = if config.sam3.enabled {
        vec![StageId::Project, StageId::Sam3, StageId::Panst3r]
    } else {
        vec![StageId::Project, StageId::Panst3r]
    };
    let vocab = vocab.clone();
    Ok(StageSpec::new(StageId::Match, params, move |p, _| {
        let stage = MatchStage::build(&p.matching, p.use_sam3, &p.grid, &p.erp, vocab.clone())
            .map_err(LoadError::Config)?;
        Ok(Box::new(stage) as Box<dyn StageRun>)
    })?
    .with_upstream(upstream))
}

/// The `match` stage, holding the crop footprints and their extents (computed once per run).
pub struct MatchStage {
    tau: f64,
    merged: bool,
    merge_overlap: f64,
    use_sam3: bool,
    splat: Arc<SplatMap>,
    footprints: Vec<BitMask>,
    footprint_extents: Vec<Option<Extent>>,
    vocab: Vocabulary,
}

impl MatchStage {
    /// Builds the footprints of the configured grid.
    pub fn new(config: &Config, vocab: Vocabulary) -> Result<Self, String> {
        Self::build(&config.matching, config.sam3.enabled, &config.projection, &config.erp, vocab)
    }

    fn build(
        m: &MatchConfig,
        use_sam3: bool,
        grid: &ProjectionConfig,
        erp: &ErpConfig,
        vocab: Vocabulary,
    ) -> Result<Self, String> {
        let grid = CropGrid::new(grid.grid_spec()).map_err(|e| format!("projection: {e}"))?;
        let erp = Erp::new(erp.width).map_err(|e| format!("erp.width: {e}"))?;
        let splat = SplatMap::new(&grid, erp);
        let footprints: Vec<BitMask> = (0..splat.len())
            .map(|k| {
                let mut m = BitMask::new(erp.width(), erp.height());
                for &e in &splat.footprint(k).erp_pixels {
                    m.set(e % erp.width(), e / erp.width());
                }
                m
            })
            .collect();
        let footprint_extents = footprints.iter().map(BitMask::extent).collect();
        Ok(Self {
            tau: m.iou_threshold,
            merged: m.affinity == Affinity::Merged,
            merge_overlap: m.merge_overlap,
            use_sam3,
            splat: Arc::new(splat),
            footprints,
            footprint_extents,
            vocab,
        })
    }

    /// Splats every crop region onto the ERP. Without `components`, a region is a class
    /// (id = class + 1); with it, `(ids, class of id)` per crop give 8-connected components.
    pub fn splat_regions(
        &self,
        crops: &[Gray8],
        components: Option<Components<'_>>,
    ) -> Vec<SplatRegion> {
        let erp = self.splat.erp();
        let mut out = Vec::new();
        for (k, labels) in crops.iter().enumerate() {
            let fp = self.splat.footprint(k);
            let mut by_region: BTreeMap<u32, BitMask> = BTreeMap::new();
            // Neighbouring pixels mostly share a region: the last one's mask is kept at hand
            // (taken out of the map, put back when the region changes).
            let mut last: Option<(u32, BitMask)> = None;
            // The footprint's pixels are in increasing order: the row is followed, not divided.
            let width = erp.width();
            let (mut row, mut row_start) = (0u32, 0u32);
            for (&e, &c) in fp.erp_pixels.iter().zip(&fp.crop_pixels) {
                while e >= row_start + width {
                    row += 1;
                    row_start += width;
                }
                let region = match components {
                    Some((ids, _)) => ids[k][c as usize] as u32,
                    None => {
                        let l = labels.as_raw()[c as usize];
                        if l == 255 { 0 } else { l as u32 + 1 }
                    }
                };
                if region == 0 {
                    continue;
                }
                let mask = match &mut last {
                    Some((r, m)) if *r == region => m,
                    _ => {
                        if let Some((r, m)) = last.take() {
                            by_region.insert(r, m);
                        }
                        let m = by_region
                            .remove(&region)
                            .unwrap_or_else(|| BitMask::new(erp.width(), erp.height()));
                        &mut last.insert((region, m)).1
                    }
                };
                mask.set(e - row_start, row);
            }
            if let Some((r, m)) = last {
                by_region.insert(r, m);
            }
            for (region, mask) in by_region {
                let class = match components {
                    Some((_, classes)) => classes[k].get(&region).copied(),
                    None => Some(region - 1),
                };
                if let Some(class) = class {
                    out.push(SplatRegion { crop: k, region, class, mask });
                }
            }
        }
        out
    }

    /// Matches decoded masks against splatted regions: the regions matched against (merged
    /// or per crop), their classes, and each mask's match.
    pub fn match_masks(
        &self,
        splats: &[SplatRegion],
        masks: &[BitMask],
    ) -> (Vec<RegionInfo>, Vec<core::MaskMatch>) {
        // IoU inside the footprint the region was seen in: where no crop looked there is no
        // label to disagree with (the poles beyond the grid's coverage, for instance).
        // Each mask's, region's and footprint's extent is found once; the intersections
        // then skip the rows and words outside both.
        let iou_in = |(m, me): (&BitMask, Option<Extent>),
                      (region, re): (&BitMask, Option<Extent>),
                      region_area: u64,
                      (footprint, fe): (&BitMask, Option<Extent>)|
         -> f64 {
            let inter = m.intersection_within(me, region, re) as f64;
            if inter == 0.0 {
                return 0.0;
            }
            let m_in = m.intersection_within(me, footprint, fe) as f64;
            let union = m_in + region_area as f64 - inter;
            if union > 0.0 { inter / union } else { 0.0 }
        };
        let mask_extents: Vec<Option<Extent>> = masks.iter().map(BitMask::extent).collect();
        let (infos, classes, iou): (Vec<RegionInfo>, Vec<u32>, Vec<Vec<f64>>) = if self.merged {
            let merged = merge_regions(
                splats,
                &self.footprints,
                &self.footprint_extents,
                self.merge_overlap,
            );
            let area: Vec<u64> = merged.iter().map(|r| r.mask.area()).collect();
            let iou = masks
                .iter()
                .zip(&mask_extents)
                .map(|(m, &me)| {
                    merged
                        .iter()
                        .enumerate()
                        .map(|(j, r)| {
                            let region = (&r.mask, r.mask_extent);
                            iou_in((m, me), region, area[j], (&r.footprint, r.footprint_extent))
                        })
                        .collect()
                })
                .collect();
            let infos = merged
                .iter()
                .enumerate()
                .map(|(j, r)| RegionInfo {
                    id: j as u32,
                    class_id: r.class,
                    class: self.vocab.name(r.class as usize).into(),
                    members: r
                        .members
                        .iter()
                        .map(|&i| [splats[i].crop as u32, splats[i].region])
                        .collect(),
                    pixels: area[j],
                })
                .collect();
            (infos, merged.iter().map(|r| r.class).collect(), iou)
        } else {
            let area: Vec<u64> = splats.iter().map(|r| r.mask.area()).collect();
            let splat_extents: Vec<Option<Extent>> =
                splats.iter().map(|r| r.mask.extent()).collect();
            let iou = masks
                .iter()
                .zip(&mask_extents)
                .map(|(m, &me)| {
                    splats
                        .iter()
                        .enumerate()
                        .map(|(i, r)| {
                            let fp = (&self.footprints[r.crop], self.footprint_extents[r.crop]);
                            iou_in((m, me), (&r.mask, splat_extents[i]), area[i], fp)
                        })
                        .collect()
                })
                .collect();
            let infos = splats
                .iter()
                .enumerate()
                .map(|(i, r)| RegionInfo {
                    id: i as u32,
                    class_id: r.class,
                    class: self.vocab.name(r.class as usize).into(),
                    members: vec![[r.crop as u32, r.region]],
                    pixels: area[i],
                })
                .collect();
            (infos, splats.iter().map(|r| r.class).collect(), iou)
        };
        (infos, assign(&iou, &classes, self.tau))
    }

    /// The raw map: every crop's labels splatted, the nearest crop centre winning overlaps.
    pub fn raw_map(&self, crops: &[Gray8]) -> Result<Gray8, String> {
        self.splat.splat_nearest(crops, 255).map_err(|e| e.to_string())
    }

    /// The ERP size.
    pub fn erp(&self) -> Erp {
        self.splat.erp()
    }
}

impl StageRun for MatchStage {
    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Recorded, StageError> {
        let cams = CAMERAS.read(item)?;
        if cams.crops.len() != self.splat.len() {
            return Err(StageError::item(format!(
                "cameras.json has {} crops but the configured grid has {}; rerun `project`",
                cams.crops.len(),
                self.splat.len()
            )));
        }
        let regions = REGIONS.read(item)?;
        let components_mode = regions.mode == RegionMode::Components;
        let mut crops = Vec::with_capacity(cams.crops.len());
        let mut ids = Vec::new();
        for c in &cams.crops {
            let index = c.index as usize;
            crops.push(region_map(index).read(item, c.width, c.height)?);
            if components_mode {
                ids.push(region_ids(index).read(item, c.width, c.height)?);
            }
        }
        let erp = self.splat.erp();
        let (w, h) = (erp.width(), erp.height());
        let raw = self.raw_map(&crops).map_err(StageError::item)?;
        out.put(&SEMANTIC_RAW, &raw)?;
        let raw_labelled = raw.as_raw().iter().filter(|&&v| v != 255).count();
        let mut record = MatchRecord {
            raw_labelled_fraction: round6(raw_labelled as f64 / erp.len() as f64),
            masks: None,
            labelled_masks: None,
            unlabelled_masks: None,
            regions: None,
            merged_regions: None,
            matched_labelled_fraction: None,
        };
        if !self.use_sam3 {
            return Ok(RECORD.record(&record)?);
        }
        let classes_of: Vec<BTreeMap<u32, u32>> = regions
            .crops
            .iter()
            .map(|c| c.regions.iter().map(|r| (r.region, r.class_id)).collect())
            .collect();
        let components = components_mode.then_some((ids.as_slice(), classes_of.as_slice()));
        let splats = self.splat_regions(&crops, components);
        let records = MASKS.read(item)?;
        let masks = decode_masks(&records)?;
        if masks.iter().any(|m| m.width() != w || m.height() != h) {
            return Err(StageError::item(format!(
                "masks.json masks are not {w}x{h}; rerun `sam3`"
            )));
        }
        let mask_area: Vec<u64> = masks.iter().map(BitMask::area).collect();
        let (infos, matched) = self.match_masks(&splats, &masks);
        let labels: Vec<Option<u32>> = matched.iter().map(|m| m.label).collect();
        let refs: Vec<&BitMask> = masks.iter().collect();
        let (class_map, inst_map) = compose(&refs, &labels, w, h);
        let sem = Gray8::from_raw(w, h, class_map)
            .map_err(|e| StageError::item_from("the matched label map", e))?;
        out.put(&SEMANTIC_MATCHED, &sem)?;
        out.put(&INSTANCES_MATCHED, &IdMap { width: w, height: h, ids: &inst_map })?;
        let labelled = matched.iter().filter(|m| m.label.is_some()).count();
        let result = Matches {
            affinity: if self.merged { Affinity::Merged } else { Affinity::PerCrop },
            iou_threshold: self.tau,
            regions: infos,
            masks: matched
                .iter()
                .enumerate()
                .map(|(k, m)| MaskInfo {
                    mask: records[k].id,
                    label: m.label,
                    class: m.label.map(|c| self.vocab.name(c as usize).to_string()),
                    best_iou: round6(m.best_iou),
                    matched_regions: m.matched.iter().map(|&j| j as u32).collect(),
                    second: m.second.map(|(c, v)| SecondBest {
                        class_id: c,
                        class: self.vocab.name(c as usize).into(),
                        iou: round6(v),
                    }),
                    area: mask_area[k],
                })
                .collect(),
        };
        out.put(&MATCHES, &result)?;
        let covered = sem.as_raw().iter().filter(|&&v| v != 255).count();
        record.masks = Some(masks.len());
        record.labelled_masks = Some(labelled);
        record.unlabelled_masks = Some(masks.len() - labelled);
        record.regions = Some(splats.len());
        record.merged_regions = Some(result.regions.len());
        record.matched_labelled_fraction = Some(round6(covered as f64 / erp.len() as f64));
        Ok(RECORD.record(&record)?)
    }
}
