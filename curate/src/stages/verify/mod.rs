//! Stage `verify`: every labelled mask is shown to a VLM as a red-outlined crop with the
//! paper's question; masks judged Incorrect are dropped (SPEC section 6).

pub mod crop;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use super::matching::read_matches;
use super::sam3::read_masks;
use super::{ItemCtx, Stage, StageError, StageId, Stats, to_json};
use crate::config::Config;
use crate::imageio::{jpeg_rgb, png_gray, png_gray16, png_rgb};
use crate::masks::BitMask;
use crate::store::{StageWriter, hash_bytes, hash_json, write_atomic};
use vlm::{Client, ClientConfig, Sampling, Verdict};

/// One line of `verdicts.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerdictRecord {
    /// Mask id.
    pub mask: u32,
    /// Class name asked about.
    pub label: String,
    /// Class id.
    pub label_id: u32,
    /// correct, incorrect, unparsed or failed.
    pub verdict: Verdict,
    /// Whether the mask is dropped from the verified map.
    pub removed: bool,
    /// The model's full reply.
    pub reply: String,
    /// Reasoning the server returned separately.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reasoning: Option<String>,
    /// `finish_reason` of the last reply.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finish_reason: Option<String>,
    /// Model name.
    pub model: String,
    /// Milliseconds from the first attempt to the answer (when it was asked).
    pub latency_ms: u64,
    /// HTTP attempts (when it was asked).
    pub attempts: u32,
    /// Whether the constrained follow-up was needed.
    pub followup: bool,
    /// Taken from the verdict cache (not asked in this run).
    pub cached: bool,
    /// The crop, relative to the item directory.
    pub crop: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// What the cache keeps per question.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CacheEntry {
    key: String,
    verdict: Verdict,
    reply: String,
    reasoning: Option<String>,
    finish_reason: Option<String>,
    latency_ms: u64,
    attempts: u32,
    followup: bool,
}

const CACHE_FILE: &str = "verify-cache.jsonl";

/// Verdict counts across the run, for the progress line.
#[derive(Debug, Default)]
pub struct Counters {
    correct: AtomicU64,
    incorrect: AtomicU64,
    unparsed: AtomicU64,
    failed: AtomicU64,
    cached: AtomicU64,
}

/// The verifier client and the runtime it runs on.
pub struct Verifier {
    client: Arc<Client>,
    runtime: tokio::runtime::Runtime,
}

impl Verifier {
    /// Builds the client from the config and checks the server (health and model) before
    /// any work.
    pub fn connect(config: &Config) -> Result<Self, String> {
        let v = &config.verify;
        let api_key = std::env::var(&v.api_key_env).ok().filter(|k| !k.is_empty());
        let cfg = ClientConfig {
            base_urls: v.base_url.0.clone(),
            model: v.model.clone(),
            api_key,
            concurrency: v.concurrency as usize,
            timeout: std::time::Duration::from_secs_f64(v.timeout_s),
            connect_timeout: std::time::Duration::from_secs_f64(v.connect_timeout_s),
            retries: v.retries,
            backoff_base: std::time::Duration::from_secs_f64(v.backoff_base_s),
            backoff_max: std::time::Duration::from_secs_f64(v.backoff_max_s),
            breaker_threshold: v.breaker_threshold,
            breaker_wait: std::time::Duration::from_secs_f64(v.breaker_wait_s),
            endpoint_cooldown: std::time::Duration::from_secs_f64(v.endpoint_cooldown_s),
            sampling: sampling(config),
        };
        let client = Client::new(cfg).map_err(|e| e.to_string())?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("curate-vlm")
            .enable_all()
            .build()
            .map_err(|e| format!("starting the verifier runtime: {e}"))?;
        runtime.block_on(client.health()).map_err(|e| format!("verify: {e}"))?;
        Ok(Self { client: Arc::new(client), runtime })
    }
}

fn sampling(config: &Config) -> Sampling {
    let v = &config.verify;
    Sampling { temperature: v.temperature, top_p: v.top_p, max_tokens: v.max_tokens, seed: v.seed }
}

/// The `verify` stage.
pub struct VerifyStage {
    verifier: Option<Verifier>,
    prompt: String,
    model: String,
    sampling_key: String,
    remove_unparsed: bool,
    max_side: u32,
    margin: f64,
    png: bool,
    params_json: serde_json::Value,
    counters: Arc<Counters>,
}

impl VerifyStage {
    /// Builds the stage; `verifier` is `None` when only fingerprints are needed.
    pub fn new(config: &Config, verifier: Option<Verifier>) -> Self {
        let v = &config.verify;
        let prompt =
            if v.prompt.is_empty() { vlm::PAPER_PROMPT.to_string() } else { v.prompt.clone() };
        let s = sampling(config);
        let sampling_key = hash_json(&(s.temperature, s.top_p, s.max_tokens, s.seed));
        // What changes a verdict: the question, the model, the sampling, the crops.
        let params_json = serde_json::json!({
            "prompt": prompt, "model": v.model, "sampling": sampling_key, "max_side": v.max_side,
            "margin": v.margin, "image_format": v.image_format, "unparsed": v.unparsed,
        });
        Self {
            verifier,
            prompt,
            model: v.model.clone(),
            sampling_key,
            remove_unparsed: v.unparsed == "remove",
            max_side: v.max_side,
            margin: v.margin,
            png: v.image_format == "png",
            params_json,
            counters: Arc::new(Counters::default()),
        }
    }

    /// The question about `label`.
    pub fn question(&self, label: &str) -> String {
        self.prompt.replace("{lbl}", label)
    }
}

impl Stage for VerifyStage {
    fn id(&self) -> StageId {
        StageId::Verify
    }

    fn params(&self) -> serde_json::Value {
        self.params_json.clone()
    }

    fn upstream(&self) -> Vec<StageId> {
        vec![StageId::Sam3, StageId::Match]
    }

    fn uses_source(&self) -> bool {
        true
    }

    fn progress_message(&self) -> Option<String> {
        let c = &self.counters;
        let in_flight = self.verifier.as_ref().map_or(0, |v| v.client.in_flight());
        Some(format!(
            "in flight {in_flight}, correct {}, incorrect {}, unparsed {}, failed {}, cached {}",
            c.correct.load(Ordering::Relaxed),
            c.incorrect.load(Ordering::Relaxed),
            c.unparsed.load(Ordering::Relaxed),
            c.failed.load(Ordering::Relaxed),
            c.cached.load(Ordering::Relaxed)
        ))
    }

    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Stats, StageError> {
        let verifier = self
            .verifier
            .as_ref()
            .ok_or_else(|| StageError::Fatal("verifier not connected".into()))?;
        let erp = &item.erp()?.rgb;
        let (w, h) = (erp.width(), erp.height());
        let matches = read_matches(item)?;
        let records = read_masks(item)?;
        let masks: Vec<BitMask> = records
            .iter()
            .map(|r| {
                r.decode().map_err(|e| StageError::Item(format!("masks.json mask {}: {e}", r.id)))
            })
            .collect::<Result<_, _>>()?;
        // The item's verdict cache survives reruns of the stage.
        let cache_path = item.dir.join(CACHE_FILE);
        let mut cache: BTreeMap<String, CacheEntry> = std::fs::read_to_string(&cache_path)
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str::<CacheEntry>(l).ok())
            .map(|e| (e.key.clone(), e))
            .collect();
        // Render every labelled mask's crop (CPU), then ask what the cache does not know.
        let mut jobs = Vec::new();
        for (k, m) in matches.masks.iter().enumerate() {
            let (Some(label_id), Some(label)) = (m.label, m.class.clone()) else { continue };
            let img = crop::render(erp, &masks[k], self.margin, self.max_side);
            let (bytes, ext) = if self.png {
                (png_rgb("crop", &img)?, "png")
            } else {
                (jpeg_rgb("crop", &img, 92)?, "jpg")
            };
            let crop_rel = format!("verify/crops/{}.{ext}", m.mask);
            out.write(&format!("crops/{}.{ext}", m.mask), &bytes)?;
            let key = hash_json(&(
                hash_bytes(&bytes),
                &label,
                self.question(&label),
                &self.model,
                &self.sampling_key,
            ));
            jobs.push((Job { index: k, label, label_id, key, crop_rel }, bytes));
        }
        let mime = if self.png { "image/png" } else { "image/jpeg" };
        let mut handles = Vec::new();
        for (job, bytes) in &jobs {
            if cache.contains_key(&job.key) {
                continue;
            }
            let client = verifier.client.clone();
            let question = self.question(&job.label);
            let bytes = bytes.clone();
            let index = job.index;
            handles.push((
                index,
                verifier.runtime.spawn(async move { client.verify(&bytes, mime, &question).await }),
            ));
        }
        let mut asked: BTreeMap<usize, vlm::Outcome> = BTreeMap::new();
        let mut fatal = None;
        for (index, h) in handles {
            match verifier.runtime.block_on(h) {
                Ok(Ok(o)) => {
                    asked.insert(index, o);
                }
                Ok(Err(e)) => {
                    fatal.get_or_insert(e.to_string());
                }
                Err(e) => {
                    fatal.get_or_insert(format!("verifier task failed: {e}"));
                }
            }
        }
        if let Some(e) = fatal {
            // Whatever was answered is kept in the cache for the rerun.
            self.save_cache(&cache_path, &mut cache, &jobs, &asked)?;
            return Err(StageError::Fatal(e));
        }
        self.save_cache(&cache_path, &mut cache, &jobs, &asked)?;
        let mut lines = String::new();
        let mut keep: Vec<Option<u32>> = vec![None; masks.len()];
        let (mut kept, mut removed, mut unparsed, mut failed, mut cached, mut sent) =
            (0u64, 0u64, 0u64, 0u64, 0u64, 0u64);
        for (job, _) in &jobs {
            let from_cache = !asked.contains_key(&job.index);
            let rec = match asked.get(&job.index) {
                Some(o) => VerdictRecord {
                    mask: records[job.index].id,
                    label: job.label.clone(),
                    label_id: job.label_id,
                    verdict: o.verdict,
                    removed: false,
                    reply: o.reply.clone(),
                    reasoning: o.reasoning.clone(),
                    finish_reason: o.finish_reason.clone(),
                    model: self.model.clone(),
                    latency_ms: o.latency_ms,
                    attempts: o.attempts,
                    followup: o.followup,
                    cached: false,
                    crop: job.crop_rel.clone(),
                    error: o.error.clone(),
                },
                None => {
                    let e = &cache[&job.key];
                    VerdictRecord {
                        mask: records[job.index].id,
                        label: job.label.clone(),
                        label_id: job.label_id,
                        verdict: e.verdict,
                        removed: false,
                        reply: e.reply.clone(),
                        reasoning: e.reasoning.clone(),
                        finish_reason: e.finish_reason.clone(),
                        model: self.model.clone(),
                        latency_ms: e.latency_ms,
                        attempts: e.attempts,
                        followup: e.followup,
                        cached: true,
                        crop: job.crop_rel.clone(),
                        error: None,
                    }
                }
            };
            let drop = match rec.verdict {
                Verdict::Incorrect => true,
                Verdict::Unparsed => self.remove_unparsed,
                Verdict::Correct | Verdict::Failed => false,
            };
            let c = &self.counters;
            match rec.verdict {
                Verdict::Correct => c.correct.fetch_add(1, Ordering::Relaxed),
                Verdict::Incorrect => c.incorrect.fetch_add(1, Ordering::Relaxed),
                Verdict::Unparsed => c.unparsed.fetch_add(1, Ordering::Relaxed),
                Verdict::Failed => c.failed.fetch_add(1, Ordering::Relaxed),
            };
            if from_cache {
                c.cached.fetch_add(1, Ordering::Relaxed);
                cached += 1;
            } else {
                sent += 1;
            }
            unparsed += u64::from(rec.verdict == Verdict::Unparsed);
            failed += u64::from(rec.verdict == Verdict::Failed);
            if drop {
                removed += 1;
            } else {
                kept += 1;
                keep[job.index] = Some(job.label_id);
            }
            let rec = VerdictRecord { removed: drop, ..rec };
            lines.push_str(&serde_json::to_string(&rec).unwrap_or_default());
            lines.push('\n');
        }
        out.write("verdicts.jsonl", lines.as_bytes())?;
        let refs: Vec<&BitMask> = masks.iter().collect();
        let (class_map, inst_map) = super::matching::core::compose(&refs, &keep, w, h);
        let sem = projection::Gray8::from_raw(w, h, class_map)
            .map_err(|e| StageError::Item(e.to_string()))?;
        out.write("semantic_verified.png", &png_gray("semantic_verified.png", &sem)?)?;
        out.write(
            "instances_verified.png",
            &png_gray16("instances_verified.png", w, h, &inst_map)?,
        )?;
        let summary = serde_json::json!({"kept": kept, "removed": removed, "unparsed": unparsed, "failed": failed});
        out.write("summary.json", &to_json(&summary))?;
        let mut stats = Stats::new();
        for (k, v) in [
            ("labelled", jobs.len() as u64),
            ("kept", kept),
            ("removed", removed),
            ("unparsed", unparsed),
            ("failed", failed),
            ("cached", cached),
            ("asked", sent),
        ] {
            stats.insert(k.into(), v.into());
        }
        if failed > 0 {
            return Err(StageError::Incomplete {
                message: format!(
                    "{failed} of {} verifier requests failed (see verify/verdicts.jsonl); rerun to retry only those",
                    jobs.len()
                ),
                stats,
            });
        }
        Ok(stats)
    }
}

impl VerifyStage {
    fn save_cache(
        &self,
        path: &std::path::Path,
        cache: &mut BTreeMap<String, CacheEntry>,
        jobs: &[(Job, Vec<u8>)],
        asked: &BTreeMap<usize, vlm::Outcome>,
    ) -> Result<(), StageError> {
        let mut changed = false;
        for (job, _) in jobs {
            // Failures are not remembered: the rerun asks again.
            if let Some(o) = asked.get(&job.index)
                && o.verdict != Verdict::Failed
            {
                cache.insert(
                    job.key.clone(),
                    CacheEntry {
                        key: job.key.clone(),
                        verdict: o.verdict,
                        reply: o.reply.clone(),
                        reasoning: o.reasoning.clone(),
                        finish_reason: o.finish_reason.clone(),
                        latency_ms: o.latency_ms,
                        attempts: o.attempts,
                        followup: o.followup,
                    },
                );
                changed = true;
            }
        }
        if changed {
            let mut text = String::new();
            for e in cache.values() {
                text.push_str(&serde_json::to_string(e).unwrap_or_default());
                text.push('\n');
            }
            write_atomic(path, text.as_bytes())?;
        }
        Ok(())
    }
}

/// One labelled mask to verify.
struct Job {
    index: usize,
    label: String,
    label_id: u32,
    key: String,
    crop_rel: String,
}
