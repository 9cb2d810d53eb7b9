//! The verifier client and the runtime it runs on, built from the configuration and checked
//! against the server before any work.

use std::sync::Arc;

use crate::config::{AnswerMode, Config, SamplingPreset, Server};
use vlm::{Client, ClientConfig, Preset, Sampling, ServerKind};

/// The verifier client and the runtime it runs on.
pub struct Verifier {
    pub(super) client: Arc<Client>,
    pub(super) runtime: tokio::runtime::Runtime,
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
            server: match v.server {
                Server::Auto => None,
                Server::Vllm => Some(ServerKind::Vllm),
                Server::Sglang => Some(ServerKind::Sglang),
                Server::Llamacpp => Some(ServerKind::Llamacpp),
                Server::Ollama => Some(ServerKind::Ollama),
                Server::Openai => Some(ServerKind::Openai),
            },
            ready_timeout: std::time::Duration::from_secs_f64(v.ready_timeout_s),
            max_reply_bytes: usize::try_from(v.max_reply_bytes).unwrap_or(usize::MAX),
            min_prompt_tokens: min_prompt_tokens(config),
            schema_answer: v.answer == AnswerMode::Schema,
            ..ClientConfig::new(v.base_url.0.clone(), v.model.clone())
        };
        let client = Client::new(cfg).map_err(|e| e.to_string())?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("curate-vlm")
            .enable_all()
            .build()
            .map_err(|e| format!("starting the verifier runtime: {e}"))?;
        let health = runtime
            .block_on(client.wait_ready(|m| eprintln!("verify: {m}")))
            .map_err(|e| format!("verify: {e}"))?;
        for e in &health.endpoints {
            eprintln!(
                "verify: {} is {}{}",
                e.url,
                e.server,
                e.serves.as_ref().map(|s| format!(", serving `{s}`")).unwrap_or_default()
            );
        }
        Ok(Self { client: Arc::new(client), runtime })
    }
}

/// A lower bound on a question's prompt tokens, for the check of the server's listed
/// context before any work: the question at six bytes a token (English runs at about four)
/// and the chat template's few tokens. The image is left out (a small crop can be a handful
/// of tokens), so only a context that certainly cannot hold a question is refused here; one
/// that is merely tight is found by the first request, which stops the run.
fn min_prompt_tokens(config: &Config) -> u32 {
    let v = &config.verify;
    let prompt = if v.prompt.is_empty() { vlm::PAPER_PROMPT } else { v.prompt.as_str() };
    u32::try_from(prompt.len() / 6).unwrap_or(u32::MAX).saturating_add(8)
}

pub(super) fn sampling(config: &Config) -> Sampling {
    let v = &config.verify;
    let preset = match v.sampling {
        SamplingPreset::Greedy => Preset::Greedy,
        SamplingPreset::Qwen3VlInstruct => Preset::Qwen3VlInstruct,
        SamplingPreset::Qwen3VlThinking => Preset::Qwen3VlThinking,
    };
    preset.sampling(v.temperature, v.top_p, v.max_tokens, v.seed)
}
