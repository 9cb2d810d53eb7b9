//! Model adapters over ONNX Runtime (`ort`, loaded dynamically): finding the runtime,
//! building sessions once per run with the configured execution providers, and checking a
//! graph's tensors against the contract before any work.

pub mod npy;
pub mod onnx_graph;
pub mod preprocess;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};

use ort::session::Session;
use ort::value::ValueType;

use crate::config::{Provider, RuntimeConfig};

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

/// The loaded ONNX Runtime.
pub struct OrtRuntime {
    /// The library file.
    pub library: PathBuf,
    /// Its version string.
    pub version: String,
    env: ort::environment::Environment,
}

static RUNTIME: OnceLock<Result<OrtRuntime, String>> = OnceLock::new();

const INSTALL_HINT: &str = "Install it with `python3 -m pip install onnxruntime==1.31.1` (or `onnxruntime-gpu` \
     for CUDA) and point ORT_DYLIB_PATH (or runtime.onnxruntime in the config) at \
     <site-packages>/onnxruntime/capi/libonnxruntime.so.1.31.1; `make setup` installs it into the project's .venv";

/// Candidate library locations, in the documented order.
pub fn library_candidates(cfg: &RuntimeConfig) -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    if !cfg.onnxruntime.as_os_str().is_empty() {
        out.push(("runtime.onnxruntime".into(), cfg.onnxruntime.clone()));
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        out.push(("ORT_DYLIB_PATH".into(), PathBuf::from(p)));
    }
    let mut venvs: Vec<(String, PathBuf)> = Vec::new();
    // The project's local venv: next to the working directory, or above the binary
    // (target/release/curate → ../../.venv).
    if let Ok(cwd) = std::env::current_dir() {
        venvs.push(("project .venv".into(), cwd.join(".venv")));
    }
    if let Ok(exe) = std::env::current_exe() {
        for up in exe.ancestors().skip(1).take(4) {
            venvs.push(("project .venv".into(), up.join(".venv")));
        }
    }
    for var in ["VIRTUAL_ENV", "CONDA_PREFIX"] {
        if let Some(p) = std::env::var_os(var) {
            venvs.push((format!("${var}"), PathBuf::from(p)));
        }
    }
    if let Some(home) = std::env::var_os("HOME") {
        venvs.push(("user site-packages".into(), PathBuf::from(home).join(".local")));
    }
    venvs.push(("system".into(), PathBuf::from("/usr/local")));
    venvs.push(("system".into(), PathBuf::from("/usr")));
    for (label, root) in venvs {
        for lib in ["lib", "lib64"] {
            let Ok(entries) = std::fs::read_dir(root.join(lib)) else { continue };
            let mut pythons: Vec<PathBuf> = entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("python3"))
                })
                .collect();
            pythons.sort();
            for py in pythons {
                for pkgs in ["site-packages", "dist-packages"] {
                    let capi = py.join(pkgs).join("onnxruntime/capi");
                    if let Ok(files) = std::fs::read_dir(&capi) {
                        let mut libs: Vec<PathBuf> = files
                            .flatten()
                            .map(|e| e.path())
                            .filter(|p| {
                                p.file_name().is_some_and(|n| {
                                    n.to_string_lossy().starts_with("libonnxruntime.so")
                                })
                            })
                            .collect();
                        // The fully versioned name first (libonnxruntime.so.1.31.1).
                        libs.sort_by_key(|p| std::cmp::Reverse(p.as_os_str().len()));
                        if let Some(l) = libs.into_iter().next() {
                            out.push((label.clone(), l));
                        }
                    }
                }
            }
        }
    }
    out
}

/// Loads ONNX Runtime once per process (the first configuration wins).
pub fn runtime(cfg: &RuntimeConfig) -> Result<&'static OrtRuntime, ModelError> {
    RUNTIME
        .get_or_init(|| {
            let candidates = library_candidates(cfg);
            let Some((source, path)) = candidates.iter().find(|(src, p)| {
                p.exists() || src == "runtime.onnxruntime" || src == "ORT_DYLIB_PATH"
            }) else {
                return Err(format!("ONNX Runtime (libonnxruntime) not found. {INSTALL_HINT}"));
            };
            if !path.exists() {
                return Err(format!(
                    "{source} points at {}, which does not exist. {INSTALL_HINT}",
                    path.display()
                ));
            }
            let builder = ort::init_from(path).map_err(|e| {
                format!(
                    "loading ONNX Runtime from {} ({source}): {e}. {INSTALL_HINT}",
                    path.display()
                )
            })?;
            let env =
                builder.with_name("curate").with_telemetry(false).build().map_err(|e| {
                    format!("initialising ONNX Runtime from {}: {e}", path.display())
                })?;
            let version = ort::info().to_string();
            Ok(OrtRuntime { library: path.clone(), version, env })
        })
        .as_ref()
        .map_err(|e| ModelError::Runtime(e.clone()))
}

/// A tensor of a graph's interface: name, element type, shape (−1 = dynamic).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// Name.
    pub name: String,
    /// Element type, e.g. `f32`, `i64`.
    pub dtype: String,
    /// Dimensions, −1 when dynamic.
    pub shape: Vec<i64>,
    /// The graph's symbolic name of each dimension (empty when it has none).
    pub symbols: Vec<String>,
}

impl TensorSpec {
    /// The shape with symbolic dimensions by name, e.g. `[1, num_points, 3]` (`?` for a
    /// dynamic dimension without a name).
    pub fn shape_text(&self) -> String {
        let dims: Vec<String> = self
            .shape
            .iter()
            .enumerate()
            .map(|(i, d)| match (d, self.symbols.get(i).filter(|s| !s.is_empty())) {
                (d, _) if *d >= 0 => d.to_string(),
                (_, Some(sym)) => sym.clone(),
                _ => "?".into(),
            })
            .collect();
        format!("[{}]", dims.join(", "))
    }
}

impl std::fmt::Display for TensorSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> =
            self.shape.iter().map(|d| if *d < 0 { "?".into() } else { d.to_string() }).collect();
        write!(f, "{} {}[{}]", self.name, self.dtype, dims.join(","))
    }
}

/// What the contract requires of one tensor: dims `None` are free.
#[derive(Debug, Clone)]
pub struct Expect {
    /// Name.
    pub name: &'static str,
    /// Element type.
    pub dtype: &'static str,
    /// Required dimensions (`None` = any); the length is the rank.
    pub dims: Vec<Option<i64>>,
}

impl Expect {
    /// An `f32` tensor.
    pub fn f32(name: &'static str, dims: Vec<Option<i64>>) -> Self {
        Self { name, dtype: "f32", dims }
    }
}

impl std::fmt::Display for Expect {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> =
            self.dims.iter().map(|d| d.map_or("?".into(), |v| v.to_string())).collect();
        write!(f, "{} {}[{}]", self.name, self.dtype, dims.join(","))
    }
}

/// A graph interface curate knows: the tensors a stage binds by name. Outputs beyond these
/// are allowed (never read); inputs beyond these and the optional ones are not (a run could
/// not feed them).
#[derive(Debug, Clone)]
pub struct Contract {
    /// Which graph, e.g. "SAM3 vision encoder".
    pub what: &'static str,
    /// Required inputs.
    pub inputs: Vec<Expect>,
    /// Required outputs.
    pub outputs: Vec<Expect>,
    /// Inputs the stage feeds when the graph declares them.
    pub optional_inputs: Vec<&'static str>,
}

impl Contract {
    /// What keeps a graph with these tensors from fitting, one line each (empty: it fits).
    pub fn problems(&self, inputs: &[TensorSpec], outputs: &[TensorSpec]) -> Vec<String> {
        let mut problems = Vec::new();
        for (kind, expected, found) in
            [("input", &self.inputs, inputs), ("output", &self.outputs, outputs)]
        {
            for e in expected {
                match found.iter().find(|f| f.name == e.name) {
                    None => problems.push(format!("missing {kind} `{e}`")),
                    Some(f) => {
                        let rank_ok = f.shape.len() == e.dims.len();
                        let dims_ok = rank_ok
                            && e.dims
                                .iter()
                                .zip(&f.shape)
                                .all(|(want, got)| want.is_none_or(|w| *got < 0 || *got == w));
                        if f.dtype != e.dtype || !dims_ok {
                            problems.push(format!("{kind} expected `{e}`, found `{f}`"));
                        }
                    }
                }
            }
        }
        for f in inputs {
            if !self.inputs.iter().any(|e| e.name == f.name)
                && !self.optional_inputs.contains(&f.name.as_str())
            {
                problems.push(format!("unexpected input `{f}`"));
            }
        }
        problems
    }
}

fn dtype_name(t: &ValueType) -> (String, Vec<i64>, Vec<String>) {
    match t {
        ValueType::Tensor { ty, shape, dimension_symbols } => {
            let name = match format!("{ty:?}").as_str() {
                "Float32" => "f32".to_string(),
                "Float16" => "f16".to_string(),
                "Int64" => "i64".to_string(),
                "Int32" => "i32".to_string(),
                "Uint8" => "u8".to_string(),
                "Bool" => "bool".to_string(),
                other => other.to_lowercase(),
            };
            (name, shape.iter().copied().collect(), dimension_symbols.iter().cloned().collect())
        }
        other => (format!("{other:?}"), Vec::new(), Vec::new()),
    }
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
