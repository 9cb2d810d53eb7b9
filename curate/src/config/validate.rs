//! Range checks of the configuration: each section checks its own keys, naming the key on
//! failure (modes are checked when read: see [`super::modes`]).

use super::{
    AuditConfig, Config, ConfigError, ErpConfig, MatchConfig, Panst3rConfig, ProjectionConfig,
    RuntimeConfig, Sam3Generator, VerifyConfig,
};

impl Config {
    /// Checks every range, section by section in file order, naming the key on failure.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.erp.validate()?;
        self.projection.validate()?;
        self.sam3.generator.validate()?;
        self.panst3r.validate()?;
        self.matching.validate()?;
        self.verify.validate()?;
        self.consensus.validate()?;
        self.audit.validate()?;
        self.runtime.validate()?;
        self.check_sharing()
    }

    /// `verify.share_across_views`: the shared verdicts are applied by `consensus`, so it
    /// must run, and the verifier with it.
    fn check_sharing(&self) -> Result<(), ConfigError> {
        let v = &self.verify;
        unit("verify.share_overlap", v.share_overlap)?;
        if v.share_across_views && !(v.enabled && self.consensus.enabled) {
            return Err(range(
                "verify.share_across_views",
                "true".into(),
                "needs verify.enabled and consensus.enabled (consensus applies the shared verdicts)",
            ));
        }
        Ok(())
    }
}

impl super::ConsensusConfig {
    /// `[consensus]`: shares in 0–1, a sampling step, non-negative tolerances.
    fn validate(&self) -> Result<(), ConfigError> {
        if self.sample_step == 0 || self.sample_step > 64 {
            return Err(range(
                "consensus.sample_step",
                self.sample_step.to_string(),
                "must be between 1 and 64",
            ));
        }
        for (key, v) in [
            ("consensus.occlusion_abs_m", self.occlusion_abs_m),
            ("consensus.occlusion_rel", self.occlusion_rel),
            ("consensus.voxel_m", self.voxel_m),
        ] {
            if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                return Err(range(key, v.to_string(), "must be between 0 and 10"));
            }
        }
        for (key, v) in [
            ("consensus.min_seen", self.min_seen),
            ("consensus.confirm", self.confirm),
            ("consensus.relabel", self.relabel),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                return Err(range(key, v.to_string(), "must be a share above 0 and at most 1"));
            }
        }
        if self.relabel_views == 0 {
            return Err(range(
                "consensus.relabel_views",
                self.relabel_views.to_string(),
                "must be at least 1",
            ));
        }
        if self.relabel <= 0.5 {
            return Err(range(
                "consensus.relabel",
                self.relabel.to_string(),
                "must be above 0.5, so that one class at most can win a mask",
            ));
        }
        Ok(())
    }
}

impl ErpConfig {
    /// `[erp]`: the working width.
    fn validate(&self) -> Result<(), ConfigError> {
        if self.width < 64 || self.width > 16384 || !self.width.is_multiple_of(2) {
            return Err(range(
                "erp.width",
                self.width.to_string(),
                "must be an even number between 64 and 16384",
            ));
        }
        Ok(())
    }
}

impl ProjectionConfig {
    /// `[projection]`: the view count, the field of view, and a grid that can be built.
    fn validate(&self) -> Result<(), ConfigError> {
        if self.views < 3 && self.fov_deg.is_none() {
            return Err(range(
                "projection.views",
                self.views.to_string(),
                "must be at least 3 unless fov_deg is set",
            ));
        }
        if let Some(fov) = self.fov_deg
            && !(fov > 1.0 && fov < 179.0)
        {
            return Err(range(
                "projection.fov_deg",
                fov.to_string(),
                "must be between 1 and 179 degrees",
            ));
        }
        projection::CropGrid::new(self.grid_spec()).map_err(|err| ConfigError::Range {
            key: "projection".into(),
            value: format!(
                "{}x{} views×rows, {}x{} px",
                self.views, self.rows, self.crop_width, self.crop_height
            ),
            origin: String::new(),
            message: err.to_string(),
        })?;
        Ok(())
    }
}

impl Sam3Generator {
    /// `[sam3]`: the mask generator's thresholds, point grid, crops and clean-up areas.
    fn validate(&self) -> Result<(), ConfigError> {
        unit("sam3.pred_iou_thresh", self.pred_iou_thresh)?;
        unit("sam3.stability_score_thresh", self.stability_score_thresh)?;
        unit("sam3.box_nms_thresh", self.box_nms_thresh)?;
        unit("sam3.crop_nms_thresh", self.crop_nms_thresh)?;
        unit("sam3.crop_overlap_ratio", self.crop_overlap_ratio)?;
        self.validate_counts()?;
        if !(self.stability_score_offset >= 0.0 && self.stability_score_offset.is_finite()) {
            return Err(range(
                "sam3.stability_score_offset",
                self.stability_score_offset.to_string(),
                "must be ≥ 0",
            ));
        }
        // Areas in cells of the decoder's 288 × 288 low-resolution masks.
        for (key, area) in [
            ("sam3.max_hole_area", self.max_hole_area),
            ("sam3.max_sprinkle_area", self.max_sprinkle_area),
        ] {
            if area > 288 * 288 {
                return Err(range(
                    key,
                    area.to_string(),
                    "must be between 0 and 82944 (cells of the 288×288 low-resolution mask; 0 = off)",
                ));
            }
        }
        if let Some(t) = self.object_score_thresh
            && !t.is_finite()
        {
            return Err(range(
                "sam3.object_score_thresh",
                t.to_string(),
                "must be a finite logit (leave it unset for no object-score gate)",
            ));
        }
        Ok(())
    }

    /// The point grid, the batch and the crop layers.
    fn validate_counts(&self) -> Result<(), ConfigError> {
        if !(1..=128).contains(&self.points_per_side) {
            return Err(range(
                "sam3.points_per_side",
                self.points_per_side.to_string(),
                "must be between 1 and 128",
            ));
        }
        if self.points_per_side_y > 128 {
            return Err(range(
                "sam3.points_per_side_y",
                self.points_per_side_y.to_string(),
                "must be between 0 and 128",
            ));
        }
        if !(1..=1024).contains(&self.points_per_batch) {
            return Err(range(
                "sam3.points_per_batch",
                self.points_per_batch.to_string(),
                "must be between 1 and 1024",
            ));
        }
        if self.crop_n_layers > 3 {
            return Err(range(
                "sam3.crop_n_layers",
                self.crop_n_layers.to_string(),
                "must be between 0 and 3",
            ));
        }
        if self.crop_n_points_downscale_factor < 1 {
            return Err(range(
                "sam3.crop_n_points_downscale_factor",
                "0".into(),
                "must be at least 1",
            ));
        }
        Ok(())
    }
}

impl Panst3rConfig {
    /// `[panst3r]`: the thresholds, iterations and input scale.
    fn validate(&self) -> Result<(), ConfigError> {
        unit("panst3r.score_thresh", self.score_thresh)?;
        unit("panst3r.mask_threshold", self.mask_threshold)?;
        unit("panst3r.overlap_threshold", self.overlap_threshold)?;
        if !(1..=8).contains(&self.iterations) {
            return Err(range(
                "panst3r.iterations",
                self.iterations.to_string(),
                "must be between 1 and 8",
            ));
        }
        if self.input_scale > 2 {
            return Err(range(
                "panst3r.input_scale",
                self.input_scale.to_string(),
                "must be 0 (the graph decides), 1 or 2",
            ));
        }
        Ok(())
    }
}

impl MatchConfig {
    /// `[match]`: τ and the merge overlap.
    fn validate(&self) -> Result<(), ConfigError> {
        unit("match.iou_threshold", self.iou_threshold)?;
        if self.iou_threshold >= 1.0 {
            // The test is strict (IoU > τ): at 1 no mask could ever match.
            return Err(range(
                "match.iou_threshold",
                self.iou_threshold.to_string(),
                "must be below 1: a match needs IoU strictly above τ, so at 1 nothing ever matches",
            ));
        }
        unit("match.merge_overlap", self.merge_overlap)
    }
}

impl VerifyConfig {
    /// `[verify]`: the servers, the request, the waits and the answer's limits.
    fn validate(&self) -> Result<(), ConfigError> {
        if self.base_url.0.is_empty() {
            return Err(range("verify.base_url", "[]".into(), "needs at least one URL"));
        }
        for url in &self.base_url.0 {
            if !(url.starts_with("http://") || url.starts_with("https://")) {
                return Err(range(
                    "verify.base_url",
                    url.clone(),
                    "must start with http:// or https://",
                ));
            }
        }
        if !(1..=4096).contains(&self.concurrency) {
            return Err(range(
                "verify.concurrency",
                self.concurrency.to_string(),
                "must be between 1 and 4096",
            ));
        }
        self.validate_request()?;
        self.validate_waits()?;
        if !self.prompt.is_empty() && !self.prompt.contains("{lbl}") {
            return Err(range("verify.prompt", format!("{:?}", self.prompt), "must contain {lbl}"));
        }
        if self.api_key_env.is_empty()
            || !self.api_key_env.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(range(
                "verify.api_key_env",
                self.api_key_env.clone(),
                "must be the NAME of an environment variable (letters, digits, _), never the key",
            ));
        }
        Ok(())
    }

    /// What one request asks for: the crop, the sampling, the answer's length.
    fn validate_request(&self) -> Result<(), ConfigError> {
        if !(64..=4096).contains(&self.max_side) || !self.max_side.is_multiple_of(32) {
            return Err(range(
                "verify.max_side",
                self.max_side.to_string(),
                "must be a multiple of 32 between 64 and 4096",
            ));
        }
        if !(0.0..=2.0).contains(&self.margin) {
            return Err(range("verify.margin", self.margin.to_string(), "must be between 0 and 2"));
        }
        if !(0.0..=2.0).contains(&self.temperature) {
            return Err(range(
                "verify.temperature",
                self.temperature.to_string(),
                "must be between 0 and 2",
            ));
        }
        if !(self.top_p > 0.0 && self.top_p <= 1.0) {
            return Err(range("verify.top_p", self.top_p.to_string(), "must be in (0, 1]"));
        }
        if !(8..=65536).contains(&self.max_tokens) {
            return Err(range(
                "verify.max_tokens",
                self.max_tokens.to_string(),
                "must be between 8 and 65536",
            ));
        }
        Ok(())
    }

    /// Timeouts, retries, back-off, the breaker and the reply cap.
    fn validate_waits(&self) -> Result<(), ConfigError> {
        if !(self.timeout_s > 0.0 && self.timeout_s <= 3600.0) {
            return Err(range(
                "verify.timeout_s",
                self.timeout_s.to_string(),
                "must be in (0, 3600]",
            ));
        }
        if !(self.connect_timeout_s > 0.0 && self.connect_timeout_s <= 600.0) {
            return Err(range(
                "verify.connect_timeout_s",
                self.connect_timeout_s.to_string(),
                "must be in (0, 600]",
            ));
        }
        if self.retries > 20 {
            return Err(range(
                "verify.retries",
                self.retries.to_string(),
                "must be between 0 and 20",
            ));
        }
        for (key, val) in [
            ("verify.breaker_wait_s", self.breaker_wait_s),
            ("verify.backoff_base_s", self.backoff_base_s),
            ("verify.backoff_max_s", self.backoff_max_s),
            ("verify.endpoint_cooldown_s", self.endpoint_cooldown_s),
            ("verify.ready_timeout_s", self.ready_timeout_s),
        ] {
            if !(0.0..=3600.0).contains(&val) {
                return Err(range(key, val.to_string(), "must be between 0 and 3600 seconds"));
            }
        }
        if self.breaker_threshold < 1 {
            return Err(range("verify.breaker_threshold", "0".into(), "must be at least 1"));
        }
        if !(4096..=64 << 20).contains(&self.max_reply_bytes) {
            return Err(range(
                "verify.max_reply_bytes",
                self.max_reply_bytes.to_string(),
                "must be between 4096 and 67108864",
            ));
        }
        Ok(())
    }
}

impl AuditConfig {
    /// `[audit]`: the page size and the crop side.
    fn validate(&self) -> Result<(), ConfigError> {
        if !(1..=10_000).contains(&self.page_size) {
            return Err(range(
                "audit.page_size",
                self.page_size.to_string(),
                "must be between 1 and 10000",
            ));
        }
        if !(64..=2048).contains(&self.crop_side) {
            return Err(range(
                "audit.crop_side",
                self.crop_side.to_string(),
                "must be between 64 and 2048",
            ));
        }
        Ok(())
    }
}

impl RuntimeConfig {
    /// `[runtime]`: at least one provider.
    fn validate(&self) -> Result<(), ConfigError> {
        if self.providers.is_empty() {
            return Err(range(
                "runtime.providers",
                "[]".into(),
                "needs at least one provider, e.g. [\"cpu\"]",
            ));
        }
        Ok(())
    }
}

/// A value out of its range; [`Config::load`] fills in the origin.
fn range(key: &str, value: String, message: &str) -> ConfigError {
    ConfigError::Range { key: key.into(), value, origin: String::new(), message: message.into() }
}

/// A fraction in [0, 1].
fn unit(key: &str, value: f64) -> Result<(), ConfigError> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(range(key, value.to_string(), "must be between 0 and 1"))
    }
}
