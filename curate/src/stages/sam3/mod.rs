//! Stage `sam3`: class-agnostic masks on the whole ERP with SAM's automatic mask generator
//! on the SAM3 tracker graphs (docs/models.md, "SAM3"), seam-aware, written as COCO RLE.

pub mod amg;
pub mod probe;
mod records;

use serde::Serialize;

use self::amg::{AmgParams, GeneratedMask, Prediction, Predictor, generate};
pub use self::records::{MASKS, MaskRecord, RECORD, Sam3Record, Segmentation};
use super::{
    ItemCtx, LoadError, ModelFile, Recorded, StageError, StageId, StageRun, StageSpec, Workers,
    round6,
};
use crate::config::{Config, Sam3Generator, Seam};
use crate::masks::{BitMask, rle};
use crate::models::preprocess::resize_normalize_chw;
use crate::models::{Contract, Expect, Input, Model, ModelError};
use crate::store::StageWriter;
use projection::Rgb8;

/// Where to get the real graphs, shown when they are missing.
pub const SAM3_HINT: &str = "Download the SAM3 tracker ONNX export (onnx-community/sam3-tracker-ONNX: \
     onnx/vision_encoder.onnx and onnx/prompt_encoder_mask_decoder.onnx with their .onnx_data files) and set \
     sam3.encoder / sam3.decoder; see docs/models.md. For tests, configs/fixtures.toml points at the fixture stand-ins";

/// The embeddings the encoder hands to the decoder, by name.
pub const EMBEDDINGS: [&str; 3] =
    ["image_embeddings.0", "image_embeddings.1", "image_embeddings.2"];

/// The decoder outputs the generator reads, by name.
const DECODER_OUTPUTS: [&str; 3] = ["iou_scores", "pred_masks", "object_score_logits"];

/// The vision encoder's contract: `pixel_values` → the three embeddings (other outputs are
/// never read).
pub fn encoder_contract() -> Contract {
    let any4 = || vec![None, None, None, None];
    Contract {
        what: "SAM3 vision encoder",
        inputs: vec![Expect::f32("pixel_values", vec![None, Some(3), None, None])],
        outputs: EMBEDDINGS.iter().map(|&n| Expect::f32(n, any4())).collect(),
        optional_inputs: Vec::new(),
    }
}

/// The prompt encoder/mask decoder's contract: points, labels, an empty box list and the
/// three embeddings → IoU scores, three masks of logits and object scores per prompt.
pub fn decoder_contract() -> Contract {
    let any4 = || vec![None, None, None, None];
    let mut inputs = vec![
        Expect::f32("input_points", vec![None, None, None, Some(2)]),
        Expect { name: "input_labels", dtype: "i64", dims: vec![None, None, None] },
        Expect::f32("input_boxes", vec![None, None, Some(4)]),
    ];
    inputs.extend(EMBEDDINGS.iter().map(|&n| Expect::f32(n, any4())));
    Contract {
        what: "SAM3 prompt encoder/mask decoder",
        inputs,
        outputs: vec![
            Expect::f32("iou_scores", vec![None, None, Some(3)]),
            Expect::f32("pred_masks", vec![None, None, Some(3), None, None]),
            Expect::f32("object_score_logits", vec![None, None, Some(1)]),
        ],
        optional_inputs: Vec::new(),
    }
}

/// The two SAM3 tracker graphs, checked against the contract.
pub struct Sam3Models {
    encoder: Model,
    decoder: Model,
    input_side: usize,
    fixed_prompts: Option<usize>,
}

impl Sam3Models {
    /// Loads and checks both graphs: the contracts, then the repeatability probe
    /// ([`probe`]).
    pub fn load(config: &Config) -> Result<Self, ModelError> {
        let models =
            Self::load_unprobed(&config.runtime, &config.sam3.encoder, &config.sam3.decoder)?;
        models.probe()?;
        Ok(models)
    }

    /// Loads both graphs and checks them against the contracts and each other's declared
    /// shapes, without running them.
    pub fn load_unprobed(
        rt: &crate::config::RuntimeConfig,
        encoder_path: &std::path::Path,
        decoder_path: &std::path::Path,
    ) -> Result<Self, ModelError> {
        let enc = encoder_contract();
        let dec = decoder_contract();
        let encoder = crate::models::load(rt, enc.what, encoder_path, SAM3_HINT)?;
        let decoder = crate::models::load(rt, dec.what, decoder_path, SAM3_HINT)?;
        encoder.check(&enc)?;
        decoder.check(&dec)?;
        // The embeddings the encoder produces must be the ones the decoder takes.
        for name in EMBEDDINGS {
            let (Some(a), Some(b)) = (encoder.output(name), decoder.input(name)) else {
                continue;
            };
            let clash = a.shape.len() != b.shape.len()
                || a.shape.iter().zip(&b.shape).any(|(x, y)| *x >= 0 && *y >= 0 && x != y);
            if clash {
                return Err(ModelError::Contract {
                    what: "SAM3 encoder/decoder pair".into(),
                    path: decoder_path.to_path_buf(),
                    detail: format!(
                        "encoder output `{a}` does not fit decoder input `{b}`: the two graphs are not from the same export"
                    ),
                });
            }
        }
        let side =
            encoder.input("pixel_values").map(|t| t.shape[2]).filter(|&s| s > 0).unwrap_or(1008)
                as usize;
        let fixed_prompts = decoder
            .input("input_points")
            .map(|t| t.shape[1])
            .filter(|&p| p > 0)
            .map(|p| p as usize);
        Ok(Self { encoder, decoder, input_side: side, fixed_prompts })
    }
}

struct OrtPredictor<'a> {
    models: &'a Sam3Models,
    /// The encoder's outputs named in [`EMBEDDINGS`], in that order.
    embeddings: Vec<(Vec<i64>, Vec<f32>)>,
    encoder_ms: f64,
    decoder_ms: f64,
}

impl Predictor for OrtPredictor<'_> {
    fn set_image(&mut self, window: &Rgb8) -> Result<(), String> {
        let t = std::time::Instant::now();
        let s = self.models.input_side;
        let pixels = resize_normalize_chw(window, s, s, 0.5, 0.5);
        let out = self
            .models
            .encoder
            .run(
                vec![("pixel_values", Input::F32(vec![1, 3, s as i64, s as i64], pixels))],
                &EMBEDDINGS,
            )
            .map_err(|e| e.to_string())?;
        self.embeddings = out;
        self.encoder_ms += t.elapsed().as_secs_f64() * 1e3;
        Ok(())
    }

    fn predict(
        &mut self,
        points: &[[f64; 2]],
        w: u32,
        h: u32,
        sink: &mut dyn FnMut(Prediction<'_>),
    ) -> Result<(), String> {
        let t = std::time::Instant::now();
        let s = self.models.input_side as f64;
        // A graph with a fixed prompt axis takes exactly that many prompts per call: a
        // larger batch is split, a short part padded with its last point.
        let step = self.models.fixed_prompts.unwrap_or(points.len()).max(1);
        for (part, chunk) in points.chunks(step).enumerate() {
            let n = self.models.fixed_prompts.unwrap_or(chunk.len());
            let mut coords = Vec::with_capacity(n * 4);
            let mut labels = Vec::with_capacity(n * 2);
            for i in 0..n {
                let p = chunk[i.min(chunk.len() - 1)];
                coords.extend([
                    (p[0] * s / w as f64) as f32,
                    (p[1] * s / h as f64) as f32,
                    0.0,
                    0.0,
                ]);
                labels.extend([1i64, -1]);
            }
            let mut inputs = vec![
                ("input_points", Input::F32(vec![1, n as i64, 2, 2], coords)),
                ("input_labels", Input::I64(vec![1, n as i64, 2], labels)),
                ("input_boxes", Input::F32(vec![1, 0, 4], Vec::new())),
            ];
            for (name, (shape, data)) in EMBEDDINGS.iter().zip(&self.embeddings) {
                inputs.push((name, Input::F32Ref(shape.clone(), data)));
            }
            let k = chunk.len();
            self.models
                .decoder
                .run_with(inputs, &DECODER_OUTPUTS, |out| -> Result<(), String> {
                    let [(ishape, iou), (mshape, logits), (oshape, object)] = out else {
                        return Err("the decoder returned fewer outputs than asked".into());
                    };
                    let side = *mshape.last().ok_or("pred_masks has no dimensions")? as usize;
                    if mshape.len() != 5
                        || mshape[3] as usize != side
                        || logits.len() < k * 3 * side * side
                    {
                        return Err(format!(
                            "pred_masks has shape {mshape:?}, expected [1, {n}, 3, S, S]"
                        ));
                    }
                    if iou.len() < k * 3 || object.len() < k {
                        return Err(format!(
                            "iou_scores {ishape:?} / object_score_logits {oshape:?} for {n} prompts"
                        ));
                    }
                    sink(Prediction {
                        first: part * step,
                        iou: &iou[..k * 3],
                        object: &object[..k],
                        side,
                        logits: &logits[..k * 3 * side * side],
                    });
                    Ok(())
                })
                .map_err(|e| e.to_string())??;
        }
        self.decoder_ms += t.elapsed().as_secs_f64() * 1e3;
        Ok(())
    }
}

/// Decodes every mask of `masks.json`.
pub fn decode_masks(records: &[MaskRecord]) -> Result<Vec<BitMask>, StageError> {
    records
        .iter()
        .map(|r| {
            r.decode().map_err(|e| StageError::Upstream {
                stage: StageId::Sam3,
                what: format!("masks.json mask {}: {e}", r.id),
            })
        })
        .collect()
}

/// A generated mask with its origin.
#[derive(Debug, Clone)]
pub struct Merged {
    /// The mask.
    pub mask: GeneratedMask,
    /// From the rolled pass, crossing the seam.
    pub seam: bool,
}

/// Merges the direct pass with the pass on the panorama rolled by half its width (masks
/// already rolled back), so that an object cut by the seam is one mask: direct masks that
/// touch exactly one border are pieces of such objects when a rolled-pass mask that crosses
/// the seam covers them; those pieces go and the whole object comes from the rolled pass.
pub fn merge_seam(
    direct: Vec<GeneratedMask>,
    rolled: Vec<GeneratedMask>,
    width: u32,
    nms_thresh: f64,
) -> Vec<Merged> {
    let half = width / 2;
    let mut keep: Vec<Merged> = Vec::new();
    let mut pieces = Vec::new();
    for m in direct {
        let (l, r) = (m.mask.column_any(0), m.mask.column_any(width - 1));
        if l ^ r {
            pieces.push(m);
        } else {
            keep.push(Merged { mask: m, seam: false });
        }
    }
    let mut seam_objects = Vec::new();
    for m in rolled {
        // Interior in the rolled frame: it does not touch the rolled image's borders, which
        // are the original columns half − 1 and half.
        let interior = !m.mask.column_any(half - 1) && !m.mask.column_any(half);
        let crosses = m.mask.column_any(0) && m.mask.column_any(width - 1);
        if interior && crosses {
            seam_objects.push(m);
        }
    }
    for p in pieces {
        let area = p.mask.area();
        let covered = seam_objects.iter().any(|s| 2 * s.mask.intersection(&p.mask) >= area);
        if !covered {
            keep.push(Merged { mask: p, seam: false });
        }
    }
    keep.extend(seam_objects.into_iter().map(|m| Merged { mask: m, seam: true }));
    // Duplicates across the passes: mask-IoU NMS (boxes are meaningless across the seam).
    let mut order: Vec<usize> = (0..keep.len()).collect();
    order.sort_by(|&a, &b| {
        keep[b].mask.predicted_iou.total_cmp(&keep[a].mask.predicted_iou).then(a.cmp(&b))
    });
    let mut removed = vec![false; keep.len()];
    let mut out = Vec::new();
    for (pos, &i) in order.iter().enumerate() {
        if removed[i] {
            continue;
        }
        for &j in &order[pos + 1..] {
            if !removed[j] && keep[i].mask.mask.iou(&keep[j].mask.mask) > nms_thresh {
                removed[j] = true;
            }
        }
        out.push(keep[i].clone());
    }
    out
}

/// Rolls an RGB image left by `shift` columns: `out[x] = img[(x + shift) mod w]`.
pub fn roll_left(img: &Rgb8, shift: u32) -> Rgb8 {
    let (w, h) = (img.width(), img.height());
    let mut out = Rgb8::filled(w, h, [0; 3]);
    for y in 0..h {
        for x in 0..w {
            out.set_pixel(x, y, img.pixel((x + shift) % w, y));
        }
    }
    out
}

/// What decides the masks: the working width and the generator's parameters (the graphs
/// join the fingerprint by content hash).
#[derive(Debug, Clone, Serialize)]
struct Sam3Params {
    erp_width: u32,
    sam3: Sam3ParamsBody,
}

#[derive(Debug, Clone, Serialize)]
struct Sam3ParamsBody {
    enabled: bool,
    #[serde(flatten)]
    generator: Sam3Generator,
}

impl From<&Sam3Generator> for AmgParams {
    fn from(s: &Sam3Generator) -> Self {
        AmgParams {
            points_x: s.points_per_side,
            points_y: if s.points_per_side_y == 0 {
                s.points_per_side
            } else {
                s.points_per_side_y
            },
            batch: s.points_per_batch as usize,
            pred_iou_thresh: s.pred_iou_thresh as f32,
            stability_thresh: s.stability_score_thresh as f32,
            stability_offset: s.stability_score_offset as f32,
            mask_threshold: s.mask_threshold as f32,
            box_nms_thresh: s.box_nms_thresh,
            crop_layers: s.crop_n_layers,
            crop_nms_thresh: s.crop_nms_thresh,
            crop_overlap_ratio: s.crop_overlap_ratio,
            crop_points_downscale: s.crop_n_points_downscale_factor,
            min_region_area: s.min_mask_region_area,
            max_hole_area: s.max_hole_area,
            max_sprinkle_area: s.max_sprinkle_area,
            object_score_thresh: s.object_score_thresh.map(|t| t as f32),
        }
    }
}

/// The `sam3` stage's spec.
pub fn spec(config: &Config) -> Result<StageSpec, LoadError> {
    let s = &config.sam3;
    let params = Sam3Params {
        erp_width: config.erp.width,
        sam3: Sam3ParamsBody { enabled: s.enabled, generator: s.generator.clone() },
    };
    let models = vec![
        ModelFile { key: "sam3.encoder", path: s.encoder.clone() },
        ModelFile { key: "sam3.decoder", path: s.decoder.clone() },
    ];
    Ok(StageSpec::new(StageId::Sam3, params, |p, ctx| {
        let g = &p.sam3.generator;
        let stage = Sam3Stage {
            params: AmgParams::from(g),
            seam: g.seam == Seam::Roll,
            models: Sam3Models::load(ctx.config)?,
        };
        Ok(Box::new(stage) as Box<dyn StageRun>)
    })?
    .with_source()
    .with_models(models)
    .with_workers(Workers::One))
}

/// The `sam3` stage, with its graphs loaded.
pub struct Sam3Stage {
    params: AmgParams,
    seam: bool,
    models: Sam3Models,
}

impl StageRun for Sam3Stage {
    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Recorded, StageError> {
        let models = &self.models;
        let erp = &item.erp()?.rgb;
        let (w, h) = (erp.width(), erp.height());
        let mut predictor =
            OrtPredictor { models, embeddings: Vec::new(), encoder_ms: 0.0, decoder_ms: 0.0 };
        let t = std::time::Instant::now();
        let fatal = |e: String| StageError::fatal(format!("SAM3 inference failed: {e}"));
        let direct = generate(&mut predictor, erp, &self.params).map_err(fatal)?;
        let n_direct = direct.len();
        let merged = if self.seam {
            let rolled_img = roll_left(erp, w / 2);
            let rolled = generate(&mut predictor, &rolled_img, &self.params)
                .map_err(fatal)?
                .into_iter()
                .map(|mut m| {
                    m.mask = m.mask.rolled(w / 2);
                    m.point[0] = (m.point[0] + (w / 2) as f64) % w as f64;
                    m
                })
                .collect();
            merge_seam(direct, rolled, w, self.params.box_nms_thresh)
        } else {
            direct.into_iter().map(|m| Merged { mask: m, seam: false }).collect()
        };
        let total_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut records: Vec<(MaskRecord, u64)> = merged
            .into_iter()
            .filter_map(|m| {
                let b = m.mask.mask.bbox()?;
                let area = m.mask.mask.area();
                let c = m.mask.crop_box;
                Some((
                    MaskRecord {
                        id: 0,
                        segmentation: Segmentation {
                            size: [h, w],
                            counts: rle::encode(&m.mask.mask),
                        },
                        area,
                        bbox: [b[0], b[1], b[2] - b[0] + 1, b[3] - b[1] + 1],
                        predicted_iou: round6(m.mask.predicted_iou as f64),
                        stability_score: round6(m.mask.stability_score as f64),
                        point: [round6(m.mask.point[0]), round6(m.mask.point[1])],
                        crop_box: [c[0], c[1], c[2] - c[0], c[3] - c[1]],
                        seam: m.seam,
                    },
                    area,
                ))
            })
            .collect();
        // Largest first; ties broken by position so the order never depends on timing.
        records.sort_by(|a, b| {
            b.1.cmp(&a.1)
                .then(a.0.bbox.cmp(&b.0.bbox))
                .then(a.0.segmentation.counts.cmp(&b.0.segmentation.counts))
        });
        let records: Vec<MaskRecord> = records
            .into_iter()
            .enumerate()
            .map(|(i, (mut r, _))| {
                r.id = i as u32;
                r
            })
            .collect();
        out.put(&MASKS, &records)?;
        Ok(RECORD.record(&Sam3Record {
            masks: records.len(),
            seam_masks: records.iter().filter(|r| r.seam).count(),
            direct_pass_masks: n_direct,
            encoder_ms: predictor.encoder_ms.round() as u64,
            decoder_ms: predictor.decoder_ms.round() as u64,
            postprocess_ms: (total_ms - predictor.encoder_ms - predictor.decoder_ms)
                .max(0.0)
                .round() as u64,
        })?)
    }
}

#[cfg(test)]
mod tests;
