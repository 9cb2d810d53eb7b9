//! Finding and loading ONNX Runtime: the library's candidate locations, in the documented
//! order, and the one runtime of the process.

use std::path::PathBuf;
use std::sync::OnceLock;

use super::ModelError;
use crate::config::RuntimeConfig;

/// The loaded ONNX Runtime.
pub struct OrtRuntime {
    /// The library file.
    pub library: PathBuf,
    /// Its version string.
    pub version: String,
    pub(super) env: ort::environment::Environment,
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
