//! Range checks of the configuration, each naming its key (modes are checked when read:
//! see [`super::modes`]).

use super::{Config, ConfigError};

impl Config {
    /// Checks every range, naming the key on failure.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let range = |key: &str, value: String, message: &str| ConfigError::Range {
            key: key.into(),
            value,
            origin: String::new(),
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
            origin: String::new(),
            message: err.to_string(),
        })?;
        let s = &self.sam3.generator;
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
        // Areas in cells of the decoder's 288 × 288 low-resolution masks.
        for (key, area) in [
            ("sam3.max_hole_area", s.max_hole_area),
            ("sam3.max_sprinkle_area", s.max_sprinkle_area),
        ] {
            if area > 288 * 288 {
                return Err(range(
                    key,
                    area.to_string(),
                    "must be between 0 and 82944 (cells of the 288×288 low-resolution mask; 0 = off)",
                ));
            }
        }
        if let Some(t) = s.object_score_thresh
            && !t.is_finite()
        {
            return Err(range(
                "sam3.object_score_thresh",
                t.to_string(),
                "must be a finite logit (leave it unset for no object-score gate)",
            ));
        }
        let q = &self.panst3r;
        unit("panst3r.score_thresh", q.score_thresh)?;
        unit("panst3r.mask_threshold", q.mask_threshold)?;
        unit("panst3r.overlap_threshold", q.overlap_threshold)?;
        if !(1..=8).contains(&q.iterations) {
            return Err(range(
                "panst3r.iterations",
                q.iterations.to_string(),
                "must be between 1 and 8",
            ));
        }
        if q.input_scale > 2 {
            return Err(range(
                "panst3r.input_scale",
                q.input_scale.to_string(),
                "must be 0 (the graph decides), 1 or 2",
            ));
        }
        let m = &self.matching;
        unit("match.iou_threshold", m.iou_threshold)?;
        if m.iou_threshold >= 1.0 {
            // The test is strict (IoU > τ): at 1 no mask could ever match.
            return Err(range(
                "match.iou_threshold",
                m.iou_threshold.to_string(),
                "must be below 1: a match needs IoU strictly above τ, so at 1 nothing ever matches",
            ));
        }
        unit("match.merge_overlap", m.merge_overlap)?;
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
            ("verify.ready_timeout_s", v.ready_timeout_s),
        ] {
            if !(0.0..=3600.0).contains(&val) {
                return Err(range(key, val.to_string(), "must be between 0 and 3600 seconds"));
            }
        }
        if v.breaker_threshold < 1 {
            return Err(range("verify.breaker_threshold", "0".into(), "must be at least 1"));
        }
        if !(4096..=64 << 20).contains(&v.max_reply_bytes) {
            return Err(range(
                "verify.max_reply_bytes",
                v.max_reply_bytes.to_string(),
                "must be between 4096 and 67108864",
            ));
        }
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
        let a = &self.audit;
        if !(1..=10_000).contains(&a.page_size) {
            return Err(range(
                "audit.page_size",
                a.page_size.to_string(),
                "must be between 1 and 10000",
            ));
        }
        if !(64..=2048).contains(&a.crop_side) {
            return Err(range(
                "audit.crop_side",
                a.crop_side.to_string(),
                "must be between 64 and 2048",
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
            origin: String::new(),
            message: "must be between 0 and 1".into(),
        })
    }
}
