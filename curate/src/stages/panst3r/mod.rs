//! Stage `panst3r`: coarse semantic labels on the crops. All crops of a panorama go through
//! the graph in one multi-view call (docs/models.md, "PanSt3R"); the panoptic result is reduced to one
//! label map per crop and its regions.

pub mod postprocess;
mod records;

use std::collections::BTreeMap;

use serde::Serialize;

use self::postprocess::{PanopticParams, panoptic_v2};
pub use self::records::{
    CropRegions, Panst3rRecord, QueryRecord, RECORD, REGIONS, RegionRecord, Regions, region_ids,
    region_map,
};
use super::project::{CAMERAS, Cameras};
use super::{
    ItemCtx, LoadError, ModelFile, Recorded, StageError, StageId, StageRun, StageSpec, Workers,
    round6,
};
use crate::artifacts::IdMap;
use crate::config::{Config, RegionMode};
use crate::masks::{BitMask, components};
use crate::models::preprocess::resize_normalize_chw;
use crate::models::{Contract, Expect, Input, Model, ModelError};
use crate::store::StageWriter;
use crate::vocab::Vocabulary;
use projection::Gray8;

/// Where to get the real graph, shown when it is missing.
pub const PANST3R_HINT: &str = "No public ONNX export of PanSt3R exists: export one with tools/export/panst3r_to_onnx.py \
     (needs the PanSt3R code and checkpoint; see docs/models.md) and set panst3r.model. For tests, \
     configs/fixtures.toml points at the fixture stand-in";

/// The PanSt3R graph's contract: all crops in one call → class logits per query and masks
/// per view and query; `class_emb` when the embeddings are not baked in.
pub fn contract() -> Contract {
    Contract {
        what: "PanSt3R",
        inputs: vec![Expect::f32("images", vec![Some(1), None, Some(3), None, None])],
        outputs: vec![
            Expect::f32("pred_logits", vec![Some(1), None, None]),
            Expect::f32("pred_masks", vec![Some(1), None, None, None, None]),
        ],
        optional_inputs: vec!["class_emb"],
    }
}

/// The PanSt3R graph and, when it takes them as input, the class embeddings.
pub struct Panst3rModel {
    model: Model,
    class_emb: Option<(usize, usize, Vec<f32>)>,
    /// 1: crops as they are; 2: upsampled to twice their size for the graph.
    scale: u32,
}

impl Panst3rModel {
    /// Loads and checks the graph against the contract and the vocabulary.
    pub fn load(config: &Config, vocab: &Vocabulary) -> Result<Self, ModelError> {
        let path = &config.panst3r.model;
        let model = crate::models::load(&config.runtime, "PanSt3R", path, PANST3R_HINT)?;
        model.check(&contract())?;
        let contract = |detail: String| ModelError::Contract {
            what: "PanSt3R".into(),
            path: path.clone(),
            detail,
        };
        let scale = input_scale(&model, config).map_err(contract)?;
        let wants_emb = model.input("class_emb");
        let emb_path = &config.panst3r.class_embeddings;
        let class_emb = match (wants_emb, emb_path.as_os_str().is_empty()) {
            (Some(spec), false) => {
                let npy = crate::models::npy::read_f32_2d(emb_path)
                    .map_err(|e| contract(format!("panst3r.class_embeddings: {e}")))?;
                if npy.rows != vocab.len() {
                    return Err(contract(format!(
                        "panst3r.class_embeddings {} has {} rows but the vocabulary has {} classes",
                        emb_path.display(),
                        npy.rows,
                        vocab.len()
                    )));
                }
                if spec.shape.len() != 2
                    || (spec.shape[1] > 0 && spec.shape[1] as usize != npy.cols)
                {
                    return Err(contract(format!(
                        "input `{spec}` does not take [{}, {}] embeddings",
                        npy.rows, npy.cols
                    )));
                }
                Some((npy.rows, npy.cols, npy.data))
            }
            (Some(spec), true) => {
                return Err(contract(format!(
                    "the graph has input `{spec}`: set panst3r.class_embeddings to a .npy of SigLIP text embeddings \
                     [{} classes, 768] (see docs/models.md)",
                    vocab.len()
                )));
            }
            (None, false) => {
                return Err(contract(format!(
                    "the graph has no class_emb input (its class embeddings are baked in), but panst3r.class_embeddings \
                     is set to {}; remove it",
                    emb_path.display()
                )));
            }
            (None, true) => None,
        };
        if let Some(t) = model.outputs.iter().find(|t| t.name == "pred_logits")
            && t.shape.len() == 3
            && t.shape[2] > 0
            && t.shape[2] as usize != vocab.len()
        {
            return Err(contract(format!(
                "output `{t}` has {} classes but the vocabulary has {}",
                t.shape[2],
                vocab.len()
            )));
        }
        Ok(Self { model, class_emb, scale })
    }
}

/// The crop upsampling a graph needs: its fixed `images` height and width must be the crop
/// size (scale 1) or twice it (scale 2, the released "512" checkpoints); a dynamic one takes
/// `panst3r.input_scale` (1 when 0). An explicit setting must agree with a fixed shape.
pub fn input_scale(model: &Model, config: &Config) -> Result<u32, String> {
    let p = &config.projection;
    let (ch, cw) = (p.crop_height as i64, p.crop_width as i64);
    let Some(images) = model.input("images") else { return Ok(1) };
    let (h, w) = match images.shape.as_slice() {
        [_, _, _, h, w] => (*h, *w),
        _ => return Ok(1),
    };
    let wanted = config.panst3r.input_scale;
    if h <= 0 || w <= 0 {
        return Ok(wanted.max(1));
    }
    let fits = |s: i64| h == ch * s && w == cw * s;
    let scale = match (fits(1), fits(2)) {
        (true, _) => 1,
        (_, true) => 2,
        _ => {
            return Err(format!(
                "input `{images}` takes {h}x{w} images, but the crops are {ch}x{cw}: export for \
                 --height {ch} --width {cw} (the crops as they are) or --height {} --width {} \
                 (crops upsampled ×2, the released 512 checkpoints' input size)",
                2 * ch,
                2 * cw
            ));
        }
    };
    if wanted != 0 && wanted != scale {
        return Err(format!(
            "panst3r.input_scale = {wanted}, but input `{images}` takes {h}x{w} images (scale {scale} \
             for {ch}x{cw} crops); set panst3r.input_scale = 0 to follow the graph"
        ));
    }
    Ok(scale)
}

/// What decides the crop labels: the post-processing parameters, the region mode and the
/// vocabulary (the graph and the class embeddings join the fingerprint by content hash).
#[derive(Debug, Clone, Serialize)]
struct Panst3rParams {
    score_thresh: f64,
    mask_threshold: f64,
    overlap_threshold: f64,
    iterations: u32,
    regions: RegionMode,
    vocabulary: Vec<String>,
    // Unset (0) means "as the graph says", and the graph's hash is an input already.
    #[serde(skip_serializing_if = "is_zero")]
    input_scale: u32,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}

/// The `panst3r` stage's spec.
pub fn spec(config: &Config, vocab: &Vocabulary) -> Result<StageSpec, LoadError> {
    let q = &config.panst3r;
    let params = Panst3rParams {
        score_thresh: q.score_thresh,
        mask_threshold: q.mask_threshold,
        overlap_threshold: q.overlap_threshold,
        iterations: q.iterations,
        regions: q.regions,
        vocabulary: vocab.names().to_vec(),
        input_scale: q.input_scale,
    };
    let models = vec![
        ModelFile { key: "panst3r.model", path: q.model.clone() },
        ModelFile { key: "panst3r.class_embeddings", path: q.class_embeddings.clone() },
    ];
    let vocab = vocab.clone();
    Ok(StageSpec::new(StageId::Panst3r, params, move |p, ctx| {
        let stage = Panst3rStage {
            params: PanopticParams {
                score_thresh: p.score_thresh as f32,
                mask_threshold: p.mask_threshold as f32,
                overlap_threshold: p.overlap_threshold as f32,
                iterations: p.iterations,
            },
            mode: p.regions,
            model: Panst3rModel::load(ctx.config, &vocab)?,
            vocab: vocab.clone(),
        };
        Ok(Box::new(stage) as Box<dyn StageRun>)
    })?
    .with_upstream(vec![StageId::Project])
    .with_models(models)
    .with_workers(Workers::One))
}

/// The `panst3r` stage, with its graph loaded.
pub struct Panst3rStage {
    params: PanopticParams,
    mode: RegionMode,
    vocab: Vocabulary,
    model: Panst3rModel,
}

impl StageRun for Panst3rStage {
    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Recorded, StageError> {
        let m = &self.model;
        let cams = CAMERAS.read(item)?;
        let views = cams.crops.len();
        let (cw, ch) = cams
            .crops
            .first()
            .map(|c| (c.width, c.height))
            .ok_or_else(|| StageError::item("cameras.json lists no crops"))?;
        if cams.crops.iter().any(|c| (c.width, c.height) != (cw, ch)) {
            return Err(StageError::item(
                "crops of different sizes cannot go through PanSt3R in one call",
            ));
        }
        let plane = (cw * ch) as usize;
        // The graph's input size: the crops, or twice them, upsampled bilinearly with
        // half-pixel centres on floats before the normalisation (as torchvision's Resize in
        // the upstream demo, which has them at 512×384).
        let (iw, ih) = ((cw * m.scale) as usize, (ch * m.scale) as usize);
        let images = self.images(item, &cams, (cw, ch), (iw, ih))?;
        let t = std::time::Instant::now();
        let mut inputs =
            vec![("images", Input::F32(vec![1, views as i64, 3, ih as i64, iw as i64], images))];
        if let Some((rows, cols, data)) = &m.class_emb {
            inputs.push(("class_emb", Input::F32(vec![*rows as i64, *cols as i64], data.clone())));
        }
        let outputs = m
            .model
            .run(inputs, &["pred_logits", "pred_masks"])
            .map_err(|e| StageError::fatal_from("PanSt3R inference failed", e))?;
        let model_ms = t.elapsed().as_secs_f64() * 1e3;
        let [(ls, logits), (ms, masks)] = &outputs[..] else {
            return Err(StageError::fatal("PanSt3R returned fewer outputs than asked"));
        };
        let bad = |what: String| {
            StageError::fatal(format!(
                "PanSt3R returned {what}; the graph does not fit the contract"
            ))
        };
        if ls.len() != 3 || ms.len() != 5 || ms[1] as usize != views || ms[2] != ls[1] {
            return Err(bad(format!("pred_logits {ls:?} and pred_masks {ms:?} for {views} views")));
        }
        let (q, c) = (ls[1] as usize, ls[2] as usize);
        if c != self.vocab.len() {
            return Err(bad(format!("{c} classes for a vocabulary of {}", self.vocab.len())));
        }
        let (mh, mw) = (ms[3] as usize, ms[4] as usize);
        let t = std::time::Instant::now();
        let pan = panoptic_v2(
            logits,
            masks,
            (views, q, c),
            (mh, mw),
            (ch as usize, cw as usize),
            &self.params,
        );
        let post_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut crops = Vec::with_capacity(views);
        let mut labelled = 0u64;
        for (v, labels) in pan.labels.iter().enumerate() {
            let (regions, n) =
                self.crop_regions(out, &pan, cams.crops[v].index, labels, (cw, ch))?;
            labelled += n;
            crops.push(regions);
        }
        let queries = pan
            .queries
            .iter()
            .enumerate()
            .map(|(i, qi)| QueryRecord {
                query: i as u32,
                class_id: qi.label as u32,
                class: self.vocab.name(qi.label).into(),
                score: round6(qi.score as f64),
                kept: qi.kept,
                selected: qi.selected,
                area: qi.area,
            })
            .collect();
        let n_regions: usize = crops.iter().map(|c| c.regions.len()).sum();
        let record = Regions { mode: self.mode, crops, queries };
        out.put(&REGIONS, &record)?;
        Ok(RECORD.record(&Panst3rRecord {
            regions: n_regions,
            labelled_fraction: round6(labelled as f64 / (views * plane) as f64),
            model_ms: model_ms.round() as u64,
            postprocess_ms: post_ms.round() as u64,
        })?)
    }
}

impl Panst3rStage {
    /// The crops as the graph's input: `[views, 3, ih, iw]`, normalised.
    fn images(
        &self,
        item: &ItemCtx<'_>,
        cams: &Cameras,
        (cw, ch): (u32, u32),
        (iw, ih): (usize, usize),
    ) -> Result<Vec<f32>, StageError> {
        let in_plane = iw * ih;
        let mut images = vec![0f32; cams.crops.len() * 3 * in_plane];
        for (v, cam) in cams.crops.iter().enumerate() {
            let crop = super::project::crop(cam.index as usize).read(item, cw, ch)?;
            let out = &mut images[v * 3 * in_plane..(v + 1) * 3 * in_plane];
            if self.model.scale == 1 {
                for (i, px) in crop.as_raw().chunks_exact(3).enumerate() {
                    for c in 0..3 {
                        out[c * in_plane + i] = (px[c] as f32 / 255.0 - 0.5) / 0.5;
                    }
                }
            } else {
                out.copy_from_slice(&resize_normalize_chw(&crop, iw, ih, 0.5, 0.5));
            }
        }
        Ok(images)
    }

    /// Writes crop `index`'s label map (and component ids) and returns its regions and its
    /// labelled pixels.
    fn crop_regions(
        &self,
        out: &mut StageWriter,
        pan: &postprocess::Panoptic,
        index: u32,
        labels: &[u8],
        (cw, ch): (u32, u32),
    ) -> Result<(CropRegions, u64), StageError> {
        let (map, ids_map) = (region_map(index as usize), region_ids(index as usize));
        let img = Gray8::from_raw(cw, ch, labels.to_vec())
            .map_err(|e| StageError::item_from("a crop label map", e))?;
        out.put(&map, &img)?;
        let mut per_class: BTreeMap<u8, u64> = BTreeMap::new();
        for &l in labels {
            *per_class.entry(l).or_default() += 1;
        }
        let void = per_class.remove(&255).unwrap_or(0);
        let labelled = labels.len() as u64 - void;
        let class_score = |cls: u8| {
            pan.queries
                .iter()
                .filter(|qi| qi.selected && qi.label == cls as usize)
                .map(|qi| qi.score as f64)
                .fold(0.0, f64::max)
        };
        let mut regions = Vec::new();
        if self.mode == RegionMode::Components {
            let mut ids = vec![0u16; labels.len()];
            let mut next = 1u32;
            for &cls in per_class.keys() {
                let (lab, sizes) = components(&BitMask::from_labels(labels, cw, ch, cls));
                for (i, &l) in lab.iter().enumerate() {
                    if l != 0 {
                        ids[i] = (next + l - 1) as u16;
                    }
                }
                for (k, &size) in sizes.iter().enumerate() {
                    regions.push(RegionRecord {
                        region: next + k as u32,
                        class_id: cls as u32,
                        class: self.vocab.name(cls as usize).into(),
                        pixels: size,
                        score: round6(class_score(cls)),
                    });
                }
                next += sizes.len() as u32;
            }
            out.put(&ids_map, &IdMap { width: cw, height: ch, ids: &ids })?;
        } else {
            for (&cls, &n) in per_class.iter() {
                regions.push(RegionRecord {
                    // In "class" mode the region id is the class id + 1.
                    region: cls as u32 + 1,
                    class_id: cls as u32,
                    class: self.vocab.name(cls as usize).into(),
                    pixels: n,
                    score: round6(class_score(cls)),
                });
            }
        }
        Ok((CropRegions { index, void_pixels: void, regions }, labelled))
    }
}
