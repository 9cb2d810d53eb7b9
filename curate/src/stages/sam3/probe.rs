//! The decoder's load-time repeatability probe. Two graphs with identical names and shapes
//! can differ in whether they compute at all: a straight export of Hugging Face's prompt
//! encoder joins the point tokens and the (empty, `[1,0,4]`) box tokens with a `Concat` on
//! the token axis, which ONNX Runtime 1.31.1 sizes from the empty input's other dims, so each
//! prompt gets tokens of uninitialised memory (docs/models.md). Such a graph gives different
//! masks for the same prompts from one call to the next. The probe runs the pair on a fixed
//! synthetic image and refuses it, naming the likely cause and the fix, when
//! - the same prompts give different outputs before and after a differently sized call, or
//! - a prompt's outputs depend on the other prompts of its call (a one-prompt call, with the
//!   same empty box list, against the same prompt inside a larger call), or
//! - the shapes of the first call do not fit what the graphs declare (symbolic dims are
//!   bound by this call and must agree between the encoder's outputs and the decoder's
//!   inputs and outputs).

use std::collections::BTreeMap;

use super::{EMBEDDINGS, Sam3Models};
use crate::models::{Input, ModelError, TensorSpec};

/// Largest difference allowed between outputs that must be equal, relative to
/// `1 + max |x|` of the reference: calls of different sizes may round differently (other
/// GEMM blockings), uninitialised tokens change the outputs by orders of magnitude more.
const REL_TOL: f32 = 1e-5;

/// What the probe checked, for `models inspect`.
#[derive(Debug, Clone)]
pub struct ProbeReport {
    /// The mask side of `pred_masks` in the first call.
    pub mask_side: usize,
    /// The embedding shapes the encoder produced.
    pub embeddings: Vec<(String, Vec<i64>)>,
    /// Largest relative difference seen between outputs that must be equal.
    pub max_rel_diff: f32,
}

/// One decoder call's outputs: iou `[P*3]`, logits `[P*3*S*S]`, object `[P]`, with the
/// shapes as returned.
struct Outputs {
    shapes: [Vec<i64>; 3],
    iou: Vec<f32>,
    logits: Vec<f32>,
    object: Vec<f32>,
}

impl Outputs {
    /// The values of prompt `p` (`side` = mask side), all outputs concatenated.
    fn prompt(&self, p: usize, side: usize) -> Vec<f32> {
        let m = 3 * side * side;
        let mut v = self.iou[p * 3..p * 3 + 3].to_vec();
        v.extend_from_slice(&self.logits[p * m..(p + 1) * m]);
        v.push(self.object[p]);
        v
    }
}

/// `max |a − b| / (1 + max |a|)`; infinite when lengths differ or a value is not finite.
fn rel_diff(a: &[f32], b: &[f32]) -> f32 {
    if a.len() != b.len() {
        return f32::INFINITY;
    }
    let mut scale = 0f32;
    let mut diff = 0f32;
    for (&x, &y) in a.iter().zip(b) {
        if !x.is_finite() || !y.is_finite() {
            return f32::INFINITY;
        }
        scale = scale.max(x.abs());
        diff = diff.max((x - y).abs());
    }
    diff / (1.0 + scale)
}

/// A smooth synthetic image with a few distinct regions, normalised as the stage does,
/// `[3, side, side]`.
fn probe_pixels(side: usize) -> Vec<f32> {
    let plane = side * side;
    let mut out = vec![0f32; 3 * plane];
    for y in 0..side {
        for x in 0..side {
            let (u, v) = (x as f32 / side as f32, y as f32 / side as f32);
            let disc = ((u - 0.3).powi(2) + (v - 0.4).powi(2)) < 0.02;
            let bar = (0.6..0.8).contains(&u) && (0.2..0.9).contains(&v);
            let rgb = if disc {
                [0.9, 0.2, 0.1]
            } else if bar {
                [0.1, 0.3, 0.9]
            } else {
                [0.5 + 0.3 * u, 0.4 + 0.2 * v, 0.3]
            };
            for (c, val) in rgb.iter().enumerate() {
                out[c * plane + y * side + x] = val * 2.0 - 1.0;
            }
        }
    }
    out
}

impl Sam3Models {
    fn probe_error(&self, detail: String) -> ModelError {
        ModelError::Contract {
            what: self.decoder.what.clone(),
            path: self.decoder.path.clone(),
            detail,
        }
    }

    /// Runs the decoder once on `points` (input frame pixels, one point and the `-1` pad
    /// per prompt, empty `input_boxes` as the stage sends).
    fn probe_call(
        &self,
        embeddings: &[(Vec<i64>, Vec<f32>)],
        points: &[[f32; 2]],
    ) -> Result<Outputs, ModelError> {
        let n = points.len();
        let coords: Vec<f32> = points.iter().flat_map(|p| [p[0], p[1], 0.0, 0.0]).collect();
        let labels: Vec<i64> = points.iter().flat_map(|_| [1i64, -1]).collect();
        let mut inputs = vec![
            ("input_points", Input::F32(vec![1, n as i64, 2, 2], coords)),
            ("input_labels", Input::I64(vec![1, n as i64, 2], labels)),
            ("input_boxes", Input::F32(vec![1, 0, 4], Vec::new())),
        ];
        for (name, (shape, data)) in EMBEDDINGS.iter().zip(embeddings) {
            inputs.push((name, Input::F32Ref(shape.clone(), data)));
        }
        let mut out = self.decoder.run(inputs, &super::DECODER_OUTPUTS)?.into_iter();
        let mut next = || out.next().unwrap_or_default();
        let ((s0, iou), (s1, logits), (s2, object)) = (next(), next(), next());
        Ok(Outputs { shapes: [s0, s1, s2], iou, logits, object })
    }

    /// Runs the probe (see the module documentation); `Err` names what failed, the likely
    /// cause and the fix.
    pub fn probe(&self) -> Result<ProbeReport, ModelError> {
        let side = self.input_side;
        let pixels = probe_pixels(side);
        let encoded = self.encoder.run(
            vec![("pixel_values", Input::F32(vec![1, 3, side as i64, side as i64], pixels))],
            &EMBEDDINGS,
        )?;
        // Symbolic dims, bound by this first call: every declared dim must fit the shape
        // produced, and one symbol one value across the encoder's outputs and the decoder's
        // inputs.
        let mut symbols = Symbols::default();
        let mut bind = |spec: &TensorSpec, got: &[i64], whose: &str| symbols.bind(spec, got, whose);
        let pair_err = |e: String| {
            self.probe_error(format!(
                "{e}: the encoder and decoder do not work together (are they from the same export?)"
            ))
        };
        for (name, (shape, _)) in EMBEDDINGS.iter().zip(&encoded) {
            if let Some(spec) = self.encoder.output(name) {
                bind(spec, shape, "encoder output").map_err(pair_err)?;
            }
            if let Some(spec) = self.decoder.input(name) {
                bind(spec, shape, "decoder input").map_err(pair_err)?;
            }
        }
        let s = side as f32;
        let fixed = self.fixed_prompts;
        // A batch of exactly `n` prompts (a fixed prompt axis takes only its own size):
        // `points`, padded with its last point.
        let batch = |points: &[[f32; 2]], n: usize| -> Vec<[f32; 2]> {
            (0..fixed.unwrap_or(n)).map(|i| points[i.min(points.len() - 1)]).collect()
        };
        let a: Vec<[f32; 2]> =
            [[0.3, 0.4], [0.7, 0.5], [0.15, 0.85]].iter().map(|p| [p[0] * s, p[1] * s]).collect();
        let b: Vec<[f32; 2]> =
            (0..5).map(|i| [(0.1 + 0.17 * i as f32) * s, (0.9 - 0.15 * i as f32) * s]).collect();
        let first = self.probe_call(&encoded, &batch(&a, a.len()))?;
        let p = first.shapes[1].get(1).copied().unwrap_or(0).max(0) as usize;
        let mask_side = first.shapes[1].last().copied().unwrap_or(0).max(0) as usize;
        let want_p = fixed.unwrap_or(a.len());
        let shapes_ok = first.shapes[0] == [1, want_p as i64, 3]
            && first.shapes[1].len() == 5
            && first.shapes[1][..3] == [1, want_p as i64, 3]
            && first.shapes[1][3] as usize == mask_side
            && mask_side > 0
            && first.shapes[2] == [1, want_p as i64, 1]
            && p == want_p;
        if !shapes_ok {
            return Err(self.probe_error(format!(
                "for {want_p} prompts the first call returned iou_scores {:?}, pred_masks {:?}, object_score_logits {:?}; expected [1,{want_p},3], [1,{want_p},3,S,S], [1,{want_p},1]",
                first.shapes[0], first.shapes[1], first.shapes[2]
            )));
        }
        for (name, shape) in super::DECODER_OUTPUTS.iter().zip(&first.shapes) {
            if let Some(spec) = self.decoder.output(name) {
                bind(spec, shape, "decoder output").map_err(|e| self.probe_error(e))?;
            }
        }
        let _other = self.probe_call(&encoded, &batch(&b, b.len()))?;
        let again = self.probe_call(&encoded, &batch(&a, a.len()))?;
        let mut worst = 0f32;
        let fix = "The usual cause is the empty-box flaw of a straight export of Hugging Face's prompt encoder: \
             it joins the point tokens and the empty input_boxes [1,0,4] tokens with a Concat on the token axis, \
             which ONNX Runtime sizes from the empty input's other dims, so each prompt also attends to \
             uninitialised memory. Fix: re-export with the box tokens reshaped to [B,P,-1,C] before that Concat \
             (tools/export/sam3_tracker_tiny.py, docs/models.md)";
        for i in 0..a.len().min(want_p) {
            let d = rel_diff(&first.prompt(i, mask_side), &again.prompt(i, mask_side));
            worst = worst.max(d);
            if d > REL_TOL {
                return Err(self.probe_error(format!(
                    "repeatability probe failed: the same {want_p} prompts gave different outputs before and after a call with {} prompts (prompt {i}: max difference {d:.3e} of the output scale). {fix}",
                    batch(&b, b.len()).len()
                )));
            }
        }
        // The first prompt alone (or, on a fixed prompt axis, among other prompts) against
        // the same prompt in the first call.
        let lone = match fixed {
            None => vec![a[0]],
            Some(_) => {
                let mut v = vec![a[0]];
                v.extend(&b);
                batch(&v, v.len())
            }
        };
        let reference = self.probe_call(&encoded, &lone)?;
        let d = rel_diff(&reference.prompt(0, mask_side), &first.prompt(0, mask_side));
        worst = worst.max(d);
        if d > REL_TOL {
            return Err(self.probe_error(format!(
                "repeatability probe failed: one prompt gave different outputs alone ({} prompt(s), empty input_boxes) than inside a call of {want_p} prompts (max difference {d:.3e} of the output scale). {fix}",
                lone.len()
            )));
        }
        Ok(ProbeReport {
            mask_side,
            embeddings: EMBEDDINGS
                .iter()
                .zip(&encoded)
                .map(|(n, (shape, _))| (n.to_string(), shape.clone()))
                .collect(),
            max_rel_diff: worst,
        })
    }
}

/// Symbolic dims bound by the probe's first call: `symbol → (value, where it was bound)`.
#[derive(Default)]
struct Symbols(BTreeMap<String, (i64, String)>);

impl Symbols {
    /// Checks `got` against `spec` (rank, fixed dims) and binds or checks its symbols.
    fn bind(&mut self, spec: &TensorSpec, got: &[i64], whose: &str) -> Result<(), String> {
        if spec.shape.len() != got.len() {
            return Err(format!(
                "{whose} `{spec}` came out with shape {got:?} in the first call (rank differs)"
            ));
        }
        for (i, (&want, &g)) in spec.shape.iter().zip(got).enumerate() {
            if want >= 0 && want != g {
                return Err(format!(
                    "{whose} `{spec}` came out with shape {got:?} in the first call"
                ));
            }
            let Some(sym) = spec.symbols.get(i).filter(|s| want < 0 && !s.is_empty()) else {
                continue;
            };
            let place = format!("{whose} {} dim {i}", spec.name);
            match self.0.get(sym) {
                Some((v, at)) if *v != g => {
                    return Err(format!(
                        "symbolic dim `{sym}` is {v} at {at} but {g} at {place} in the first call"
                    ));
                }
                Some(_) => {}
                None => {
                    self.0.insert(sym.clone(), (g, place));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_difference_flags_lengths_and_non_finite_values() {
        assert_eq!(rel_diff(&[1.0, 2.0], &[1.0, 2.0]), 0.0);
        assert!((rel_diff(&[0.0, 3.0], &[0.0, 3.4]) - 0.1).abs() < 1e-6);
        assert!(rel_diff(&[1.0], &[1.0, 2.0]).is_infinite());
        assert!(rel_diff(&[f32::NAN], &[f32::NAN]).is_infinite());
    }
}
