//! The TOML configuration: canonical keys (SPEC section 12), `--set` overrides, validation
//! with errors that name the offending key.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A configuration problem, always naming the key or file involved.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("reading config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("config {origin} is not valid TOML: {message}")]
    Syntax {
        /// File name or `--set`.
        origin: String,
        /// Parser message.
        message: String,
    },
    /// A key that does not exist.
    #[error("unknown config key `{key}` ({origin}); known keys in [{table}]: {known}")]
    UnknownKey {
        /// Dotted key.
        key: String,
        /// File or `--set`.
        origin: String,
        /// Table of the key.
        table: String,
        /// Keys that table accepts.
        known: String,
    },
    /// A value of the wrong type.
    #[error("config key `{key}` ({origin}): {message}")]
    Type {
        /// Dotted key.
        key: String,
        /// File or `--set`.
        origin: String,
        /// What was expected.
        message: String,
    },
    /// A value outside its range.
    #[error("config key `{key}` = {value}: {message}")]
    Range {
        /// Dotted key.
        key: String,
        /// The value given.
        value: String,
        /// The valid range.
        message: String,
    },
    /// A `--set` argument without `=`.
    #[error("--set expects key=value, got `{arg}`")]
    SetSyntax {
        /// The argument.
        arg: String,
    },
}

/// `[erp]`: the working panorama size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ErpConfig {
    /// Working width; height = width / 2.
    pub width: u32,
}

impl Default for ErpConfig {
    fn default() -> Self {
        Self { width: 1024 }
    }
}

/// `[projection]`: the crop grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectionConfig {
    /// Azimuth views.
    pub views: u32,
    /// Rows per view.
    pub rows: u32,
    /// Crop width.
    pub crop_width: u32,
    /// Crop height.
    pub crop_height: u32,
    /// Horizontal overlap between views, px.
    pub overlap_h: u32,
    /// Vertical overlap between rows, px.
    pub overlap_v: u32,
    /// Explicit horizontal field of view in degrees (overrides the focal derivation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<f64>,
}

impl Default for ProjectionConfig {
    fn default() -> Self {
        Self {
            views: 5,
            rows: 3,
            crop_width: 256,
            crop_height: 192,
            overlap_h: 85,
            overlap_v: 64,
            fov_deg: None,
        }
    }
}

impl ProjectionConfig {
    /// The grid parameters in the geometry crate's terms (radians inside).
    pub fn grid_spec(&self) -> projection::GridSpec {
        projection::GridSpec {
            views: self.views,
            rows: self.rows,
            crop_width: self.crop_width,
            crop_height: self.crop_height,
            overlap_h: self.overlap_h,
            overlap_v: self.overlap_v,
            hfov: self.fov_deg.map(f64::to_radians),
        }
    }
}

/// `[sam3]`: the automatic mask generator on the SAM3 tracker graphs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sam3Config {
    /// Run SAM3 at all; `false` (or `--no-sam3`) exports the raw splatted PanSt3R map.
    pub enabled: bool,
    /// `vision_encoder.onnx`.
    pub encoder: PathBuf,
    /// `prompt_encoder_mask_decoder.onnx`.
    pub decoder: PathBuf,
    /// Grid points along x.
    pub points_per_side: u32,
    /// Grid points along y; 0 = same as x (a 2:1 grid such as 32×16 is allowed).
    pub points_per_side_y: u32,
    /// Prompts per decoder call.
    pub points_per_batch: u32,
    /// Keep masks whose predicted IoU is strictly above this.
    pub pred_iou_thresh: f64,
    /// Keep masks whose stability score is at least this.
    pub stability_score_thresh: f64,
    /// Logit offset of the stability score.
    pub stability_score_offset: f64,
    /// Mask logit threshold.
    pub mask_threshold: f64,
    /// Box NMS IoU threshold.
    pub box_nms_thresh: f64,
    /// Extra crop layers of the generator (0 = whole image only).
    pub crop_n_layers: u32,
    /// NMS threshold across crop layers.
    pub crop_nms_thresh: f64,
    /// Overlap ratio of crop-layer windows.
    pub crop_overlap_ratio: f64,
    /// Point-grid downscale per crop layer.
    pub crop_n_points_downscale_factor: u32,
    /// Remove islands and fill holes smaller than this (pixels at the ERP working size).
    pub min_mask_region_area: u32,
    /// Drop masks whose object-score logit is at or below this.
    pub object_score_thresh: f64,
    /// Panorama seam handling: "roll" runs a second pass rolled by W/2 and merges, "none" does not.
    pub seam: String,
}

impl Default for Sam3Config {
    fn default() -> Self {
        Self {
            enabled: true,
            encoder: PathBuf::from("models/sam3/vision_encoder.onnx"),
            decoder: PathBuf::from("models/sam3/prompt_encoder_mask_decoder.onnx"),
            points_per_side: 32,
            points_per_side_y: 0,
            points_per_batch: 64,
            pred_iou_thresh: 0.8,
            stability_score_thresh: 0.95,
            stability_score_offset: 1.0,
            mask_threshold: 0.0,
            box_nms_thresh: 0.7,
            crop_n_layers: 0,
            crop_nms_thresh: 0.7,
            crop_overlap_ratio: 512.0 / 1500.0,
            crop_n_points_downscale_factor: 1,
            min_mask_region_area: 0,
            object_score_thresh: 0.0,
            seam: "roll".into(),
        }
    }
}

/// `[panst3r]`: coarse semantic labels on the crops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Panst3rConfig {
    /// The exported graph.
    pub model: PathBuf,
    /// `.npy` [C,768] SigLIP text embeddings; empty when baked into the graph.
    pub class_embeddings: PathBuf,
    /// Keep queries whose best class probability is above this.
    pub score_thresh: f64,
    /// "class" (one region per class per crop, the paper) or "components".
    pub regions: String,
    /// Pixel assignment threshold of the panoptic inference.
    pub mask_threshold: f64,
    /// A query survives if its assigned area is at least this fraction of its area.
    pub overlap_threshold: f64,
    /// Iterations of the panoptic inference.
    pub iterations: u32,
}

impl Default for Panst3rConfig {
    fn default() -> Self {
        Self {
            model: PathBuf::from("models/panst3r/panst3r.onnx"),
            class_embeddings: PathBuf::new(),
            score_thresh: 0.1,
            regions: "class".into(),
            mask_threshold: 0.25,
            overlap_threshold: 0.5,
            iterations: 2,
        }
    }
}

/// `[match]`: shape–label matching.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatchConfig {
    /// τ: a match is valid when IoU is strictly greater.
    pub iou_threshold: f64,
    /// "merged" or "per-crop".
    pub affinity: String,
    /// Merge same-class regions of different crops at this agreement in the shared footprint.
    pub merge_overlap: f64,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self { iou_threshold: 0.7, affinity: "merged".into(), merge_overlap: 0.5 }
    }
}

/// `[verify]`: the VLM verifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VerifyConfig {
    /// Run the verifier.
    pub enabled: bool,
    /// OpenAI-compatible base URL(s), e.g. `http://127.0.0.1:8000/v1`.
    pub base_url: UrlList,
    /// Model name sent with each request.
    pub model: String,
    /// Environment variable holding the API key (never the key itself).
    pub api_key_env: String,
    /// Requests in flight.
    pub concurrency: u32,
    /// Longest side of the crop sent.
    pub max_side: u32,
    /// Margin around the mask's box, as a fraction of the box side.
    pub margin: f64,
    /// Sampling temperature.
    pub temperature: f64,
    /// Nucleus sampling.
    pub top_p: f64,
    /// Completion token cap.
    pub max_tokens: u32,
    /// Sampling seed.
    pub seed: u64,
    /// Request timeout, seconds.
    pub timeout_s: f64,
    /// Connect timeout, seconds.
    pub connect_timeout_s: f64,
    /// Retries after the first attempt.
    pub retries: u32,
    /// Policy for unparsed replies: "keep" or "remove".
    pub unparsed: String,
    /// Prompt template; `{lbl}` is replaced by the class name. Empty = the paper's prompt.
    pub prompt: String,
    /// Image encoding of the crop: "jpeg" or "png".
    pub image_format: String,
    /// Consecutive failed requests that open the circuit breaker.
    pub breaker_threshold: u32,
    /// How long an open breaker waits for the server to recover, seconds.
    pub breaker_wait_s: f64,
    /// First retry delay, seconds (doubles per retry, jittered).
    pub backoff_base_s: f64,
    /// Longest retry delay, seconds (`Retry-After` is honoured up to the larger of this and 60 s).
    pub backoff_max_s: f64,
    /// With several endpoints: how long one that failed three times in a row is left out
    /// before it gets requests again, seconds.
    pub endpoint_cooldown_s: f64,
}

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            base_url: UrlList(vec!["http://127.0.0.1:8000/v1".into()]),
            model: "Qwen/Qwen3-VL-8B-Instruct".into(),
            api_key_env: "CURATE_VLM_API_KEY".into(),
            concurrency: 32,
            max_side: 512,
            margin: 0.25,
            temperature: 0.0,
            top_p: 1.0,
            max_tokens: 512,
            seed: 0,
            timeout_s: 180.0,
            connect_timeout_s: 5.0,
            retries: 3,
            unparsed: "keep".into(),
            prompt: String::new(),
            image_format: "jpeg".into(),
            breaker_threshold: 16,
            breaker_wait_s: 60.0,
            backoff_base_s: 0.5,
            backoff_max_s: 8.0,
            endpoint_cooldown_s: 30.0,
        }
    }
}

/// One URL or a list of URLs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "OneOrMany", into = "OneOrMany")]
pub struct UrlList(pub Vec<String>);

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

impl From<OneOrMany> for UrlList {
    fn from(v: OneOrMany) -> Self {
        match v {
            OneOrMany::One(s) => Self(vec![s]),
            OneOrMany::Many(v) => Self(v),
        }
    }
}

impl From<UrlList> for OneOrMany {
    fn from(v: UrlList) -> Self {
        if v.0.len() == 1 {
            Self::One(v.0.into_iter().next().unwrap_or_default())
        } else {
            Self::Many(v.0)
        }
    }
}

/// `[runtime]`: ONNX Runtime.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// Path to `libonnxruntime`; empty = `ORT_DYLIB_PATH`, then discovery.
    pub onnxruntime: PathBuf,
    /// Execution providers in order of preference.
    pub providers: Vec<String>,
    /// Intra-op threads per session; 0 = ONNX Runtime's default.
    pub intra_threads: u32,
    /// Images processed in parallel; 0 = number of CPUs.
    pub jobs: u32,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            onnxruntime: PathBuf::new(),
            providers: vec!["cpu".into()],
            intra_threads: 0,
            jobs: 0,
        }
    }
}

/// `[export]`: training labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExportConfig {
    /// "semantic" or "panoptic".
    pub format: String,
    /// Also write `<image>.color.png` previews.
    pub color_preview: bool,
    /// Upsample labels (nearest) to the source resolution.
    pub original_size: bool,
}

impl Default for ExportConfig {
    fn default() -> Self {
        Self { format: "semantic".into(), color_preview: false, original_size: false }
    }
}

/// `[vocabulary]`: the class list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VocabularyConfig {
    /// A text file with one class name per line; empty = the built-in ScanNet++ top-100.
    pub classes: PathBuf,
}

impl Default for VocabularyConfig {
    fn default() -> Self {
        Self { classes: PathBuf::new() }
    }
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[erp]`
    pub erp: ErpConfig,
    /// `[projection]`
    pub projection: ProjectionConfig,
    /// `[sam3]`
    pub sam3: Sam3Config,
    /// `[panst3r]`
    pub panst3r: Panst3rConfig,
    /// `[match]`
    #[serde(rename = "match")]
    pub matching: MatchConfig,
    /// `[verify]`
    pub verify: VerifyConfig,
    /// `[runtime]`
    pub runtime: RuntimeConfig,
    /// `[export]`
    pub export: ExportConfig,
    /// `[vocabulary]`
    pub vocabulary: VocabularyConfig,
}

/// Keys that are valid but absent from the serialized defaults (optional values).
const OPTIONAL_KEYS: &[&str] = &["projection.fov_deg"];

/// Path-valued keys, resolved relative to the config file that sets them.
const PATH_KEYS: &[&str] = &[
    "sam3.encoder",
    "sam3.decoder",
    "panst3r.model",
    "panst3r.class_embeddings",
    "runtime.onnxruntime",
    "vocabulary.classes",
];

impl Config {
    /// Loads the defaults, then `file` (if any), then each `--set key=value`, and validates.
    pub fn load(file: Option<&Path>, sets: &[String]) -> Result<Self, ConfigError> {
        let defaults = toml::Table::try_from(Config::default()).map_err(|e| {
            ConfigError::Syntax { origin: "defaults".into(), message: e.to_string() }
        })?;
        let mut merged = defaults.clone();
        if let Some(path) = file {
            let text = std::fs::read_to_string(path)
                .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
            let origin = path.display().to_string();
            let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
                ConfigError::Syntax { origin: origin.clone(), message: e.to_string() }
            })?;
            check_known(&table, &defaults, "", &origin)?;
            // Absolute, so the effective config saved with a run means the same files
            // wherever it is read back (`status` does).
            let base =
                path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            let base = std::fs::canonicalize(base).unwrap_or_else(|_| base.to_path_buf());
            resolve_paths(&mut table, &base);
            merge(&mut merged, table);
        }
        for arg in sets {
            let (key, value) = parse_set(arg)?;
            let mut table = toml::Table::new();
            insert_dotted(&mut table, &key, value);
            check_known(&table, &defaults, "", "--set")?;
            if let Ok(cwd) = std::env::current_dir() {
                resolve_paths(&mut table, &cwd);
            }
            merge(&mut merged, table);
        }
        let config: Config = deserialize_named(merged)?;
        config.validate()?;
        Ok(config)
    }

    /// The effective configuration as TOML text (saved with each run).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Checks every range, naming the key on failure.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let range = |key: &str, value: String, message: &str| ConfigError::Range {
            key: key.into(),
            value,
            message: message.into(),
        };
        let e = &self.erp;
        if e.width < 64 || e.width > 16384 || !e.width.is_multiple_of(2) {
            return Err(range(
                "erp.width",
                e.width.to_string(),
                "must be an even number between 64 and 16384",
            ));
        }
        let p = &self.projection;
        if p.views < 3 && p.fov_deg.is_none() {
            return Err(range(
                "projection.views",
                p.views.to_string(),
                "must be at least 3 unless fov_deg is set",
            ));
        }
        if let Some(fov) = p.fov_deg
            && !(fov > 1.0 && fov < 179.0)
        {
            return Err(range(
                "projection.fov_deg",
                fov.to_string(),
                "must be between 1 and 179 degrees",
            ));
        }
        projection::CropGrid::new(p.grid_spec()).map_err(|err| ConfigError::Range {
            key: "projection".into(),
            value: format!(
                "{}x{} views×rows, {}x{} px",
                p.views, p.rows, p.crop_width, p.crop_height
            ),
            message: err.to_string(),
        })?;
        let s = &self.sam3;
        unit("sam3.pred_iou_thresh", s.pred_iou_thresh)?;
        unit("sam3.stability_score_thresh", s.stability_score_thresh)?;
        unit("sam3.box_nms_thresh", s.box_nms_thresh)?;
        unit("sam3.crop_nms_thresh", s.crop_nms_thresh)?;
        unit("sam3.crop_overlap_ratio", s.crop_overlap_ratio)?;
        if !(1..=128).contains(&s.points_per_side) {
            return Err(range(
                "sam3.points_per_side",
                s.points_per_side.to_string(),
                "must be between 1 and 128",
            ));
        }
        if s.points_per_side_y > 128 {
            return Err(range(
                "sam3.points_per_side_y",
                s.points_per_side_y.to_string(),
                "must be between 0 and 128",
            ));
        }
        if !(1..=1024).contains(&s.points_per_batch) {
            return Err(range(
                "sam3.points_per_batch",
                s.points_per_batch.to_string(),
                "must be between 1 and 1024",
            ));
        }
        if s.crop_n_layers > 3 {
            return Err(range(
                "sam3.crop_n_layers",
                s.crop_n_layers.to_string(),
                "must be between 0 and 3",
            ));
        }
        if s.crop_n_points_downscale_factor < 1 {
            return Err(range(
                "sam3.crop_n_points_downscale_factor",
                "0".into(),
                "must be at least 1",
            ));
        }
        if !(s.stability_score_offset >= 0.0 && s.stability_score_offset.is_finite()) {
            return Err(range(
                "sam3.stability_score_offset",
                s.stability_score_offset.to_string(),
                "must be ≥ 0",
            ));
        }
        one_of("sam3.seam", &s.seam, &["roll", "none"])?;
        let q = &self.panst3r;
        unit("panst3r.score_thresh", q.score_thresh)?;
        unit("panst3r.mask_threshold", q.mask_threshold)?;
        unit("panst3r.overlap_threshold", q.overlap_threshold)?;
        one_of("panst3r.regions", &q.regions, &["class", "components"])?;
        if !(1..=8).contains(&q.iterations) {
            return Err(range(
                "panst3r.iterations",
                q.iterations.to_string(),
                "must be between 1 and 8",
            ));
        }
        let m = &self.matching;
        unit("match.iou_threshold", m.iou_threshold)?;
        unit("match.merge_overlap", m.merge_overlap)?;
        one_of("match.affinity", &m.affinity, &["merged", "per-crop"])?;
        let v = &self.verify;
        if v.base_url.0.is_empty() {
            return Err(range("verify.base_url", "[]".into(), "needs at least one URL"));
        }
        for url in &v.base_url.0 {
            if !(url.starts_with("http://") || url.starts_with("https://")) {
                return Err(range(
                    "verify.base_url",
                    url.clone(),
                    "must start with http:// or https://",
                ));
            }
        }
        if !(1..=4096).contains(&v.concurrency) {
            return Err(range(
                "verify.concurrency",
                v.concurrency.to_string(),
                "must be between 1 and 4096",
            ));
        }
        if !(64..=4096).contains(&v.max_side) || !v.max_side.is_multiple_of(32) {
            return Err(range(
                "verify.max_side",
                v.max_side.to_string(),
                "must be a multiple of 32 between 64 and 4096",
            ));
        }
        if !(0.0..=2.0).contains(&v.margin) {
            return Err(range("verify.margin", v.margin.to_string(), "must be between 0 and 2"));
        }
        if !(0.0..=2.0).contains(&v.temperature) {
            return Err(range(
                "verify.temperature",
                v.temperature.to_string(),
                "must be between 0 and 2",
            ));
        }
        if !(v.top_p > 0.0 && v.top_p <= 1.0) {
            return Err(range("verify.top_p", v.top_p.to_string(), "must be in (0, 1]"));
        }
        if !(8..=65536).contains(&v.max_tokens) {
            return Err(range(
                "verify.max_tokens",
                v.max_tokens.to_string(),
                "must be between 8 and 65536",
            ));
        }
        if !(v.timeout_s > 0.0 && v.timeout_s <= 3600.0) {
            return Err(range("verify.timeout_s", v.timeout_s.to_string(), "must be in (0, 3600]"));
        }
        if !(v.connect_timeout_s > 0.0 && v.connect_timeout_s <= 600.0) {
            return Err(range(
                "verify.connect_timeout_s",
                v.connect_timeout_s.to_string(),
                "must be in (0, 600]",
            ));
        }
        if v.retries > 20 {
            return Err(range("verify.retries", v.retries.to_string(), "must be between 0 and 20"));
        }
        for (key, val) in [
            ("verify.breaker_wait_s", v.breaker_wait_s),
            ("verify.backoff_base_s", v.backoff_base_s),
            ("verify.backoff_max_s", v.backoff_max_s),
            ("verify.endpoint_cooldown_s", v.endpoint_cooldown_s),
        ] {
            if !(0.0..=3600.0).contains(&val) {
                return Err(range(key, val.to_string(), "must be between 0 and 3600 seconds"));
            }
        }
        if v.breaker_threshold < 1 {
            return Err(range("verify.breaker_threshold", "0".into(), "must be at least 1"));
        }
        one_of("verify.unparsed", &v.unparsed, &["keep", "remove"])?;
        one_of("verify.image_format", &v.image_format, &["jpeg", "png"])?;
        if !v.prompt.is_empty() && !v.prompt.contains("{lbl}") {
            return Err(range("verify.prompt", format!("{:?}", v.prompt), "must contain {lbl}"));
        }
        if v.api_key_env.is_empty()
            || !v.api_key_env.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(range(
                "verify.api_key_env",
                v.api_key_env.clone(),
                "must be the NAME of an environment variable (letters, digits, _), never the key",
            ));
        }
        let r = &self.runtime;
        if r.providers.is_empty() {
            return Err(range(
                "runtime.providers",
                "[]".into(),
                "needs at least one provider, e.g. [\"cpu\"]",
            ));
        }
        for p in &r.providers {
            one_of("runtime.providers", p, &["cpu", "cuda", "tensorrt"])?;
        }
        one_of("export.format", &self.export.format, &["semantic", "panoptic"])?;
        Ok(())
    }
}

fn unit(key: &str, value: f64) -> Result<(), ConfigError> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::Range {
            key: key.into(),
            value: value.to_string(),
            message: "must be between 0 and 1".into(),
        })
    }
}

fn one_of(key: &str, value: &str, allowed: &[&str]) -> Result<(), ConfigError> {
    if allowed.contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::Range {
            key: key.into(),
            value: format!("{value:?}"),
            message: format!(
                "must be one of {}",
                allowed.iter().map(|a| format!("{a:?}")).collect::<Vec<_>>().join(", ")
            ),
        })
    }
}

/// Splits `key=value`; the value is read as TOML, and text that is not valid TOML is a string.
fn parse_set(arg: &str) -> Result<(String, toml::Value), ConfigError> {
    let (key, raw) =
        arg.split_once('=').ok_or_else(|| ConfigError::SetSyntax { arg: arg.into() })?;
    let key = key.trim().to_string();
    if key.is_empty() {
        return Err(ConfigError::SetSyntax { arg: arg.into() });
    }
    let raw = raw.trim();
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    Ok((key, value))
}

fn insert_dotted(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap_or_default();
    let mut cur = table;
    for part in parts {
        let entry =
            cur.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if !entry.is_table() {
            *entry = toml::Value::Table(toml::Table::new());
        }
        match entry {
            toml::Value::Table(t) => cur = t,
            _ => return,
        }
    }
    cur.insert(last.to_string(), value);
}

fn check_known(
    table: &toml::Table,
    known: &toml::Table,
    prefix: &str,
    origin: &str,
) -> Result<(), ConfigError> {
    for (k, v) in table {
        let dotted = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match known.get(k) {
            Some(toml::Value::Table(sub_known)) => {
                if let toml::Value::Table(sub) = v {
                    check_known(sub, sub_known, &dotted, origin)?;
                } else {
                    return Err(ConfigError::Type {
                        key: dotted,
                        origin: origin.into(),
                        message: "is a table; set its keys, e.g. `[table]` then `key = value`"
                            .into(),
                    });
                }
            }
            Some(_) => {}
            None if OPTIONAL_KEYS.contains(&dotted.as_str()) => {}
            None => {
                let mut names: Vec<String> = known.keys().cloned().collect();
                names.extend(
                    OPTIONAL_KEYS
                        .iter()
                        .filter_map(|o| o.strip_prefix(&format!("{prefix}.")).map(str::to_string)),
                );
                names.sort();
                return Err(ConfigError::UnknownKey {
                    key: first_leaf(dotted, v),
                    origin: origin.into(),
                    table: if prefix.is_empty() { "top level".into() } else { prefix.into() },
                    known: names.join(", "),
                });
            }
        }
    }
    Ok(())
}

/// `a.b` of an unknown table `a` holding `b = …`: the key as the user wrote it.
fn first_leaf(mut dotted: String, mut v: &toml::Value) -> String {
    while let toml::Value::Table(t) = v {
        match t.iter().next() {
            Some((k, inner)) => {
                dotted = format!("{dotted}.{k}");
                v = inner;
            }
            None => break,
        }
    }
    dotted
}

fn resolve_paths(table: &mut toml::Table, base: &Path) {
    for key in PATH_KEYS {
        let (section, name) = key.split_once('.').unwrap_or(("", key));
        if let Some(toml::Value::Table(t)) = table.get_mut(section)
            && let Some(toml::Value::String(s)) = t.get_mut(name)
            && !s.is_empty()
            && Path::new(s.as_str()).is_relative()
        {
            *s = base.join(s.as_str()).display().to_string();
        }
    }
}

fn merge(into: &mut toml::Table, from: toml::Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// Deserializes section by section so that a type error names its key.
fn deserialize_named(merged: toml::Table) -> Result<Config, ConfigError> {
    for (section, value) in &merged {
        if let toml::Value::Table(t) = value {
            for (key, v) in t {
                // One key at a time, so the error can name it.
                let mut sub = toml::Table::new();
                sub.insert(key.clone(), v.clone());
                let mut one = toml::Table::new();
                one.insert(section.clone(), toml::Value::Table(sub));
                if let Err(e) = one.try_into::<Config>() {
                    return Err(ConfigError::Type {
                        key: format!("{section}.{key}"),
                        origin: "config".into(),
                        message: format!("{}: got {}", first_line(&e.to_string()), describe(v)),
                    });
                }
            }
        }
    }
    merged.try_into::<Config>().map_err(|e| ConfigError::Type {
        key: "(config)".into(),
        origin: "config".into(),
        message: first_line(&e.to_string()).into(),
    })
}

fn first_line(s: &str) -> &str {
    s.lines().find(|l| !l.trim().is_empty()).unwrap_or(s)
}

fn describe(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("string {s:?}"),
        toml::Value::Integer(i) => format!("integer {i}"),
        toml::Value::Float(f) => format!("float {f}"),
        toml::Value::Boolean(b) => format!("boolean {b}"),
        toml::Value::Datetime(d) => format!("datetime {d}"),
        toml::Value::Array(_) => "an array".into(),
        toml::Value::Table(_) => "a table".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str) -> PathBuf {
        let p = dir.join("c.toml");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn defaults_are_the_papers() {
        let c = Config::load(None, &[]).unwrap();
        assert_eq!(c.projection.views, 5);
        assert_eq!(c.projection.overlap_h, 85);
        assert_eq!(c.matching.iou_threshold, 0.7);
        assert_eq!(c.verify.concurrency, 32);
    }

    #[test]
    fn unknown_keys_name_the_key_and_the_alternatives() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "[projection]\nveiws = 4\n");
        let err = Config::load(Some(&p), &[]).unwrap_err().to_string();
        assert!(err.contains("projection.veiws") && err.contains("views"), "{err}");
        let err = Config::load(None, &["matc.iou_threshold=0.5".into()]).unwrap_err().to_string();
        assert!(err.contains("matc.iou_threshold"), "{err}");
    }

    #[test]
    fn wrong_types_name_the_key() {
        let err =
            Config::load(None, &["projection.views=\"five\"".into()]).unwrap_err().to_string();
        assert!(err.contains("projection.views") && err.contains("five"), "{err}");
    }

    #[test]
    fn out_of_range_values_name_the_key() {
        let err = Config::load(None, &["match.iou_threshold=1.5".into()]).unwrap_err().to_string();
        assert!(err.contains("match.iou_threshold"), "{err}");
        let err = Config::load(None, &["projection.overlap_h=250".into()]).unwrap_err().to_string();
        assert!(err.contains("projection"), "{err}");
    }

    #[test]
    fn set_reads_toml_values_and_bare_strings() {
        let c = Config::load(
            None,
            &[
                "verify.model=Qwen/Qwen3-VL-8B-Instruct".into(),
                "match.iou_threshold=0.6".into(),
                "projection.fov_deg=90".into(),
                "verify.base_url=[\"http://a/v1\", \"http://b/v1\"]".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.verify.model, "Qwen/Qwen3-VL-8B-Instruct");
        assert_eq!(c.matching.iou_threshold, 0.6);
        assert_eq!(c.projection.fov_deg, Some(90.0));
        assert_eq!(c.verify.base_url.0.len(), 2);
    }

    #[test]
    fn file_paths_resolve_against_the_config_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "[sam3]\nencoder = \"m/enc.onnx\"\n");
        let c = Config::load(Some(&p), &[]).unwrap();
        assert_eq!(c.sam3.encoder, std::fs::canonicalize(dir.path()).unwrap().join("m/enc.onnx"));
    }

    #[test]
    fn effective_config_round_trips() {
        let c = Config::load(None, &["projection.fov_deg=95.5".into()]).unwrap();
        let text = c.to_toml();
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), &text);
        let back = Config::load(Some(&p), &[]).unwrap();
        // Relative paths are re-anchored at the file; everything else is unchanged.
        assert_eq!(back.projection, c.projection);
        assert_eq!(back.matching, c.matching);
        assert_eq!(back.verify, c.verify);
        assert_eq!(
            back.sam3.encoder,
            std::fs::canonicalize(dir.path()).unwrap().join(&c.sam3.encoder)
        );
    }
}
