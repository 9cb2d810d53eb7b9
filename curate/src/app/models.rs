//! `curate models inspect FILE`: a graph's tensors as ONNX Runtime loads them, and which of
//! the contracts the stages check at load time it fits (the same checks), or what keeps the
//! closest one from fitting.

use std::path::Path;

use serde::Serialize;

use super::{AppError, out, print_json};
use crate::args::InspectRequest;
use crate::config::Config;
use crate::models::{Contract, Model, TensorSpec};
use crate::stages::{LoadError, panst3r, sam3};

/// One contract tried against the graph.
#[derive(Debug, Serialize)]
struct Trial {
    contract: &'static str,
    fits: bool,
    /// What keeps it from fitting, one line each.
    problems: Vec<String>,
    /// How the stage will use a graph that fits.
    notes: Vec<String>,
}

#[derive(Debug, Serialize)]
struct Tensor {
    name: String,
    dtype: String,
    /// −1 for a dynamic dimension.
    shape: Vec<i64>,
    /// The dimensions as text, symbolic ones by name.
    dims: String,
}

impl From<&TensorSpec> for Tensor {
    fn from(t: &TensorSpec) -> Self {
        Self {
            name: t.name.clone(),
            dtype: t.dtype.clone(),
            shape: t.shape.clone(),
            dims: t.shape_text(),
        }
    }
}

#[derive(Debug, Serialize)]
struct Report {
    file: String,
    /// ONNX Runtime's build information (`GetBuildInfoString`).
    runtime: String,
    /// The library loaded.
    runtime_library: String,
    provider: String,
    inputs: Vec<Tensor>,
    outputs: Vec<Tensor>,
    /// The contracts it fits.
    fits: Vec<&'static str>,
    /// When it fits none, the one with the fewest problems.
    closest: Option<&'static str>,
    contracts: Vec<Trial>,
}

fn trial(
    model: &Model,
    contract: &Contract,
    extra: impl FnOnce(&mut Vec<String>, &mut Vec<String>),
) -> Trial {
    let mut problems = contract.problems(&model.inputs, &model.outputs);
    let mut notes = Vec::new();
    if problems.is_empty() {
        extra(&mut problems, &mut notes);
    }
    Trial { contract: contract.what, fits: problems.is_empty(), problems, notes }
}

/// The outputs a contract does not read.
fn ignored(model: &Model, contract: &Contract) -> Option<String> {
    let names: Vec<&str> = model
        .outputs
        .iter()
        .filter(|o| !contract.outputs.iter().any(|e| e.name == o.name))
        .map(|o| o.name.as_str())
        .collect();
    (!names.is_empty()).then(|| format!("outputs not read (ignored): {}", names.join(", ")))
}

/// Whether the encoder's `image_embeddings.2` has the no-memory embedding added (as
/// Hugging Face's `get_image_embeddings` does), read from the graph's nodes.
fn no_memory_note(file: &Path) -> String {
    use crate::models::onnx_graph::{AddedConstant, parse};
    const LIMIT: u64 = 512 << 20;
    let size = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    if size > LIMIT {
        return format!(
            "no-memory embedding in image_embeddings.2: cannot be told (the .onnx is {} MiB, over the {} MiB read for this; check the export, docs/models.md)",
            size >> 20,
            LIMIT >> 20
        );
    }
    let graph = match std::fs::read(file)
        .map_err(|e| e.to_string())
        .and_then(|b| parse(&b).map_err(|e| e.to_string()))
    {
        Ok(g) => g,
        Err(e) => {
            return format!("no-memory embedding in image_embeddings.2: cannot be told ({e})");
        }
    };
    match graph.added_constant(sam3::EMBEDDINGS[2]) {
        AddedConstant::Found { name, elements } => format!(
            "image_embeddings.2 includes an added constant `{name}` ({} values): the no-memory embedding, as Hugging Face's get_image_embeddings adds it",
            elements.map_or("?".into(), |n| n.to_string())
        ),
        AddedConstant::None { op } => format!(
            "image_embeddings.2 comes straight from a `{op}` with no constant added: this export leaves out the no-memory embedding, so the decoder sees other embeddings than Hugging Face's model (docs/models.md)"
        ),
        AddedConstant::Unknown(why) => {
            format!("no-memory embedding in image_embeddings.2: cannot be told ({why})")
        }
    }
}

/// The encoder to probe a decoder with: `vision_encoder.onnx` beside it, else the
/// configuration's `sam3.encoder`.
fn probe_encoder(file: &Path, config: &Config) -> Option<std::path::PathBuf> {
    let beside = file.with_file_name("vision_encoder.onnx");
    [beside, config.sam3.encoder.clone()].into_iter().find(|p| p.is_file())
}

fn trials(model: &Model, config: &Config, file: &Path) -> Vec<Trial> {
    let enc = sam3::encoder_contract();
    let dec = sam3::decoder_contract();
    let pan = panst3r::contract();
    vec![
        trial(model, &enc, |_, notes| {
            if let Some(t) = model.input("pixel_values") {
                notes.push(match (t.shape.get(2), t.shape.get(3)) {
                    (Some(&h), Some(&w)) if h > 0 && w > 0 => format!("input images {h}×{w}"),
                    _ => "input size dynamic: images are stretched to 1008×1008".into(),
                });
            }
            notes.push("embeddings bound to the decoder by name".into());
            notes.push(no_memory_note(file));
            notes.extend(ignored(model, &enc));
        }),
        trial(model, &dec, |problems, notes| {
            if let Some(t) = model.input("input_points") {
                notes.push(match t.shape.get(1) {
                    Some(&p) if p > 0 => format!(
                        "prompt axis fixed at {p}: each batch of sam3.points_per_batch prompts is split into calls of {p} (the last padded with its last point)"
                    ),
                    _ => format!("prompt axis dynamic ({}): one call per batch", t.shape_text()),
                });
            }
            if let Some(t) = model.output("pred_masks") {
                notes.push(format!("mask logits {}", t.shape_text()));
            }
            notes.extend(ignored(model, &dec));
            match probe_encoder(file, config) {
                None => notes.push(format!(
                    "repeatability probe not run: no vision_encoder.onnx beside it and sam3.encoder ({}) is not a file",
                    config.sam3.encoder.display()
                )),
                Some(enc) => match sam3::Sam3Models::load_unprobed(&config.runtime, &enc, file)
                    .and_then(|m| m.probe())
                {
                    Ok(r) => notes.push(format!(
                        "repeatability probe passed with encoder {}: same prompts, same outputs around a differently sized call, one prompt alone as in a batch (max difference {:.1e} of the output scale); embeddings {}; masks {}×{}",
                        enc.display(),
                        r.max_rel_diff,
                        r.embeddings
                            .iter()
                            .map(|(n, s)| format!("{n} {s:?}"))
                            .collect::<Vec<_>>()
                            .join(", "),
                        r.mask_side,
                        r.mask_side
                    )),
                    Err(e) => problems.push(format!("with encoder {}: {e}", enc.display())),
                },
            }
        }),
        trial(model, &pan, |problems, notes| {
            let crops = &config.projection;
            match panst3r::input_scale(model, config) {
                Ok(1) => notes.push(format!(
                    "takes the {}×{} crops as they are",
                    crops.crop_width, crops.crop_height
                )),
                Ok(s) => notes.push(format!(
                    "takes the {}×{} crops upsampled ×{s}",
                    crops.crop_width, crops.crop_height
                )),
                Err(e) => problems.push(format!("with this configuration's crops: {e}")),
            }
            notes.push(if model.input("class_emb").is_some() {
                "takes class embeddings: set panst3r.class_embeddings to a .npy [classes, 768]"
                    .into()
            } else {
                "class embeddings baked in: leave panst3r.class_embeddings empty".into()
            });
            notes.extend(ignored(model, &pan));
        }),
    ]
}

/// Prints the report; exit 0 when the graph fits a contract, 1 when it fits none.
pub(super) fn inspect(req: &InspectRequest) -> Result<u8, AppError> {
    let (file, config, json) = (req.file.as_path(), &req.config, req.json);
    const HINT: &str = "Give the path of an .onnx file (with its .onnx_data beside it, if any)";
    let model =
        crate::models::load(&config.runtime, "ONNX", file, HINT).map_err(LoadError::from)?;
    let rt = crate::models::runtime(&config.runtime).map_err(LoadError::from)?;
    let contracts = trials(&model, config, file);
    let fits: Vec<&'static str> = contracts.iter().filter(|t| t.fits).map(|t| t.contract).collect();
    let closest = if fits.is_empty() {
        contracts.iter().min_by_key(|t| t.problems.len()).map(|t| t.contract)
    } else {
        None
    };
    let report = Report {
        file: file.display().to_string(),
        runtime: rt.version.clone(),
        runtime_library: rt.library.display().to_string(),
        provider: model.provider.clone(),
        inputs: model.inputs.iter().map(Tensor::from).collect(),
        outputs: model.outputs.iter().map(Tensor::from).collect(),
        fits: fits.clone(),
        closest,
        contracts,
    };
    let code = u8::from(fits.is_empty());
    if json {
        print_json(&report)?;
        return Ok(code);
    }
    let mut lines = vec![
        report.file.clone(),
        format!("  {} ({}), provider {}", report.runtime, report.runtime_library, report.provider),
    ];
    let width = model.inputs.iter().chain(&model.outputs).map(|t| t.name.len()).max().unwrap_or(0);
    for (title, tensors) in [("inputs", &model.inputs), ("outputs", &model.outputs)] {
        lines.push(format!("{title}:"));
        for t in tensors.iter() {
            lines.push(format!("  {:width$}  {:4} {}", t.name, t.dtype, t.shape_text()));
        }
    }
    for t in report.contracts.iter().filter(|t| t.fits) {
        lines.push(format!("fits: {}", t.contract));
        lines.extend(t.notes.iter().map(|n| format!("  - {n}")));
    }
    if let Some(name) = report.closest {
        lines.push(format!(
            "fits no contract curate knows; closest: {name}, which it does not fit because:"
        ));
        for t in report.contracts.iter().filter(|t| t.contract == name) {
            lines.extend(t.problems.iter().map(|p| format!("  - {p}")));
        }
    }
    let others: Vec<String> = report
        .contracts
        .iter()
        .filter(|t| !t.fits && Some(t.contract) != report.closest)
        .map(|t| format!("{} ({} problems)", t.contract, t.problems.len()))
        .collect();
    if !others.is_empty() {
        lines.push(format!("does not fit: {} (--json lists the problems)", others.join(", ")));
    }
    for l in lines {
        if !out(format_args!("{l}")) {
            break;
        }
    }
    Ok(code)
}
