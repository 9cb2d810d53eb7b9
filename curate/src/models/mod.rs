//! Model adapters over ONNX Runtime (`ort`, loaded dynamically): finding the runtime,
//! building sessions once per run with the configured execution providers, and checking a
//! graph's tensors against the contract before any work.

mod contract;
pub mod npy;
pub mod onnx_graph;
pub mod preprocess;
mod runtime;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};

use ort::session::Session;

use crate::config::{Provider, RuntimeConfig};
use contract::dtype_name;
pub use contract::{Contract, Expect, TensorSpec};
pub use runtime::runtime;

/// Why a model cannot be used. All of these stop a run before any work.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// No ONNX Runtime library was found or it could not be loaded.
    #[error("{0}")]
    Runtime(String),
    /// The model file does not exist.
    #[error("{what} model not found at {path}. {hint}")]
    Missing {
        /// Which model.
        what: String,
        /// The configured path.
        path: PathBuf,
        /// How to get it.
        hint: String,
    },
    /// ONNX Runtime refused the file.
    #[error("loading {what} model {path}: {detail}")]
    Load {
        /// Which model.
        what: String,
        /// The file.
        path: PathBuf,
        /// ONNX Runtime's message.
        detail: String,
    },
    /// The graph's inputs or outputs do not fit the contract.
    #[error("{what} model {path} does not fit the expected interface: {detail}")]
    Contract {
        /// Which model.
        what: String,
        /// The file.
        path: PathBuf,
        /// Expected and found tensors.
        detail: String,
    },
    /// Inference failed.
    #[error("running {what} model: {detail}")]
    Run {
        /// Which model.
        what: String,
        /// ONNX Runtime's message.
        detail: String,
    },
}

/// A loaded graph: one session per run, shared by all items (inference is serialised;
/// ONNX Runtime parallelises inside each call).
pub struct Model {
    /// Which model, for messages.
    pub what: String,
    /// The file.
    pub path: PathBuf,
    /// Inputs as the graph declares them.
    pub inputs: Vec<TensorSpec>,
    /// Outputs as the graph declares them.
    pub outputs: Vec<TensorSpec>,
    /// The execution provider in use.
    pub provider: String,
    session: Mutex<Session>,
}

impl Model {
    /// Runs the graph with named inputs; returns the outputs named in `outputs`, in that
    /// order, as `(shape, f32 data)` copies.
    pub fn run(
        &self,
        inputs: Vec<(&str, Input<'_>)>,
        outputs: &[&str],
    ) -> Result<Vec<OwnedTensor>, ModelError> {
        self.run_with(inputs, outputs, |outs| {
            outs.iter().map(|(s, d)| (s.to_vec(), d.to_vec())).collect()
        })
    }

    /// Runs the graph, computing only the outputs named in `outputs` (bound by name, so
    /// their declared order and any other outputs, of any type, do not matter), and hands
    /// them to `f` in the order asked, as `f32` borrowed from ONNX Runtime (no copy). The
    /// session stays locked while `f` runs: keep it short.
    pub fn run_with<R>(
        &self,
        inputs: Vec<(&str, Input<'_>)>,
        outputs: &[&str],
        f: impl FnOnce(&[(&[i64], &[f32])]) -> R,
    ) -> Result<R, ModelError> {
        let err = |detail: String| ModelError::Run { what: self.what.clone(), detail };
        let mut values: Vec<(String, ort::session::SessionInputValue<'_>)> = Vec::new();
        for (name, input) in inputs {
            let v: ort::session::SessionInputValue<'_> = match input {
                Input::F32(shape, data) => ort::value::Tensor::from_array((shape, data))
                    .map_err(|e| err(format!("input {name}: {e}")))?
                    .into_dyn()
                    .into(),
                Input::I64(shape, data) => ort::value::Tensor::from_array((shape, data))
                    .map_err(|e| err(format!("input {name}: {e}")))?
                    .into_dyn()
                    .into(),
                Input::F32Ref(shape, data) => ort::value::TensorRef::from_array_view((shape, data))
                    .map_err(|e| err(format!("input {name}: {e}")))?
                    .into(),
            };
            values.push((name.to_string(), v));
        }
        for name in outputs {
            if !self.outputs.iter().any(|t| t.name == *name) {
                return Err(err(format!("the graph has no output {name}")));
            }
        }
        let selector = outputs
            .iter()
            .fold(ort::session::OutputSelector::no_default(), |s, name| s.with(*name));
        let options = ort::session::RunOptions::new()
            .map_err(|e| err(format!("run options: {e}")))?
            .with_outputs(selector);
        let mut session = self.session.lock().map_err(|_| err("session lock poisoned".into()))?;
        // Pipeline benchmarks only: emulate a slower accelerator by holding the session.
        if let Some(ms) = bench_delay() {
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
        let cpu_before = thread_cpu_ns();
        let results = session.run_with_options(values, &options).map_err(|e| err(e.to_string()))?;
        if let (Some(a), Some(b)) = (cpu_before, thread_cpu_ns()) {
            MODEL_THREAD_CPU_NS.fetch_add(b.saturating_sub(a), Ordering::Relaxed);
        }
        let mut views: Vec<(&[i64], &[f32])> = Vec::with_capacity(outputs.len());
        for name in outputs {
            let value = results.get(*name).ok_or_else(|| err(format!("output {name} missing")))?;
            let (shape, data) = value
                .try_extract_tensor::<f32>()
                .map_err(|e| err(format!("output {name}: {e}")))?;
            views.push((&**shape, data));
        }
        Ok(f(&views))
    }

    /// Checks the graph against the contract; the error names expected and found tensors.
    pub fn check(&self, contract: &Contract) -> Result<(), ModelError> {
        let problems = contract.problems(&self.inputs, &self.outputs);
        if problems.is_empty() {
            return Ok(());
        }
        let list =
            |v: &[TensorSpec]| v.iter().map(|t| t.to_string()).collect::<Vec<_>>().join(", ");
        Err(ModelError::Contract {
            what: self.what.clone(),
            path: self.path.clone(),
            detail: format!(
                "{}. The graph has inputs [{}] and outputs [{}]",
                problems.join("; "),
                list(&self.inputs),
                list(&self.outputs)
            ),
        })
    }

    /// The declared output named `name`.
    pub fn output(&self, name: &str) -> Option<&TensorSpec> {
        self.outputs.iter().find(|t| t.name == name)
    }

    /// The declared input named `name`.
    pub fn input(&self, name: &str) -> Option<&TensorSpec> {
        self.inputs.iter().find(|t| t.name == name)
    }
}

static MODEL_THREAD_CPU_NS: AtomicU64 = AtomicU64::new(0);

/// CPU milliseconds the calling threads spent inside `session.run` so far in this process.
/// ONNX Runtime's own intra-op pool threads are not counted, so this is all of the models'
/// CPU time only with `runtime.intra_threads = 1` (docs/performance.md uses it to tell CPU
/// time outside the models apart).
pub fn model_thread_cpu_ms() -> u64 {
    MODEL_THREAD_CPU_NS.load(Ordering::Relaxed) / 1_000_000
}

/// This thread's CPU time in nanoseconds (`CLOCK_THREAD_CPUTIME_ID`). The one `unsafe` in
/// the workspace: the clock has no safe wrapper in `std`.
#[allow(unsafe_code)]
fn thread_cpu_ns() -> Option<u64> {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec owned by this frame for the whole call, and
    // CLOCK_THREAD_CPUTIME_ID is a clock every Linux and macOS libc provides; the call
    // writes only into `ts` and reports failure through its return value.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

/// `CURATE_BENCH_MODEL_DELAY_MS`: extra milliseconds per model call, for pipeline
/// benchmarks that stand in for slower real models (docs/performance.md). Unset in use.
fn bench_delay() -> Option<u64> {
    static DELAY: OnceLock<Option<u64>> = OnceLock::new();
    *DELAY.get_or_init(|| {
        std::env::var("CURATE_BENCH_MODEL_DELAY_MS")
            .ok()
            .and_then(|v| v.parse().ok())
            .filter(|&v| v > 0)
    })
}

/// An output copied out of ONNX Runtime: shape and data.
pub type OwnedTensor = (Vec<i64>, Vec<f32>);

/// An input tensor: shape and data, owned or borrowed.
pub enum Input<'a> {
    /// `f32`, owned.
    F32(Vec<i64>, Vec<f32>),
    /// `i64`, owned.
    I64(Vec<i64>, Vec<i64>),
    /// `f32`, borrowed (no copy).
    F32Ref(Vec<i64>, &'a [f32]),
}

/// Loads `path` with the configured providers, falling back to CPU with a warning.
pub fn load(cfg: &RuntimeConfig, what: &str, path: &Path, hint: &str) -> Result<Model, ModelError> {
    if !path.is_file() {
        return Err(ModelError::Missing {
            what: what.into(),
            path: path.to_path_buf(),
            hint: hint.into(),
        });
    }
    let rt = runtime(cfg)?;
    let load_err =
        |detail: String| ModelError::Load { what: what.into(), path: path.to_path_buf(), detail };
    let build = |providers: &[Provider]| -> Result<(Session, String), String> {
        let mut b = Session::builder(&rt.env).map_err(|e| e.to_string())?;
        if cfg.intra_threads > 0 {
            b = b.with_intra_threads(cfg.intra_threads as usize).map_err(|e| e.to_string())?;
        }
        let mut eps = Vec::new();
        for p in providers {
            match p {
                Provider::Cuda => eps.push(ort::ep::CUDA::default().build().error_on_failure()),
                Provider::TensorRt => {
                    eps.push(ort::ep::TensorRT::default().build().error_on_failure())
                }
                Provider::Cpu => {}
            }
        }
        if !eps.is_empty() {
            b = b.with_execution_providers(eps).map_err(|e| e.to_string())?;
        }
        let session = b.commit_from_file(path).map_err(|e| e.to_string())?;
        let used = providers.iter().find(|&&p| p != Provider::Cpu).unwrap_or(&Provider::Cpu);
        let used = used.to_string();
        Ok((session, used))
    };
    let wants_gpu = cfg.providers.iter().any(|&p| p != Provider::Cpu);
    let (session, provider) = match build(&cfg.providers) {
        Ok(s) => s,
        Err(e) if wants_gpu => {
            crate::say!(
                "warning: {what}: execution providers {:?} unavailable ({e}); falling back to CPU",
                cfg.providers
            );
            build(&[Provider::Cpu]).map_err(load_err)?
        }
        Err(e) => return Err(load_err(e)),
    };
    let spec = |o: &ort::value::Outlet| {
        let (dtype, shape, symbols) = dtype_name(o.dtype());
        TensorSpec { name: o.name().to_string(), dtype, shape, symbols }
    };
    let inputs = session.inputs().iter().map(spec).collect();
    let outputs = session.outputs().iter().map(spec).collect();
    Ok(Model {
        what: what.into(),
        path: path.to_path_buf(),
        inputs,
        outputs,
        provider,
        session: Mutex::new(session),
    })
}

/// Content hash of a model, including an external-data file beside it, cached by size and
/// mtime in `cache_file` so multi-gigabyte models are hashed once.
pub fn model_hash(path: &Path, cache_file: &Path) -> Result<String, crate::store::StoreError> {
    use crate::store::{StampedHash, stamped_hash};
    let mut cache: std::collections::BTreeMap<String, StampedHash> = std::fs::read(cache_file)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    let mut parts = Vec::new();
    let mut changed = false;
    // External-data side files (graphs over 2 GB keep their weights beside the .onnx).
    let mut files = vec![path.to_path_buf()];
    for side in [
        path.with_extension("onnx_data"),
        PathBuf::from(format!("{}.data", path.display())),
        path.with_extension("data"),
    ] {
        if side.is_file() && !files.contains(&side) {
            files.push(side);
        }
    }
    for f in files {
        let key = f.display().to_string();
        let h = stamped_hash(&f, cache.get(&key))?;
        if cache.get(&key) != Some(&h) {
            cache.insert(key, h.clone());
            changed = true;
        }
        parts.push(h.hash);
    }
    // The cache only saves rehashing: a cache that cannot be written is not an error.
    if changed && let Ok(bytes) = serde_json::to_vec_pretty(&cache) {
        let _ = crate::store::write_atomic(cache_file, &bytes);
    }
    Ok(if parts.len() == 1 {
        parts.remove(0)
    } else {
        crate::store::hash_json(&parts).map_err(|e| crate::store::StoreError {
            action: "hashing",
            path: path.to_path_buf(),
            source: std::io::Error::other(e),
        })?
    })
}
