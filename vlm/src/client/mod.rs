//! The client: bounded concurrency, readiness, server profiles, retries with jittered
//! exponential backoff honouring `Retry-After`, a circuit breaker, capped replies, and the
//! constrained follow-up.

use std::sync::atomic::{AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use serde_json::Value;
use tokio::sync::Semaphore;

use crate::error::VlmError;
use crate::parse::{Parsed, answer_text, parse_verdict};
use crate::policy::{self, Disposition};
use crate::profile::{Listing, ServerKind};
use crate::request::{Sampling, chat_body, followup_body, followup_room, probe_body};
use crate::text::{bound_text, tail_text};

pub(crate) mod choose;
mod health;
mod transport;
mod verify;

use transport::*;

/// Client settings. [`ClientConfig::new`] gives the defaults; set fields with struct update
/// syntax.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// Base URLs (`http://host:8000/v1`); requests are spread over them.
    pub base_urls: Vec<String>,
    /// Model name.
    pub model: String,
    /// Bearer token, from the environment (never logged).
    pub api_key: Option<String>,
    /// Requests in flight.
    pub concurrency: usize,
    /// Whole-request timeout.
    pub timeout: Duration,
    /// Connect timeout.
    pub connect_timeout: Duration,
    /// Retries after the first attempt (for transient failures; "busy" answers do not use
    /// them up).
    pub retries: u32,
    /// First backoff delay.
    pub backoff_base: Duration,
    /// Longest backoff delay (also the cap on `Retry-After`, at least 60 s).
    pub backoff_max: Duration,
    /// Consecutive failed attempts that open the circuit breaker.
    pub breaker_threshold: u32,
    /// How long an open breaker waits for the server to recover before giving up; also how
    /// long a server may answer nothing but "busy" (429/503) before the run stops.
    pub breaker_wait: Duration,
    /// With several endpoints: how long one that failed three times in a row (or did not
    /// answer the health check) is left out before it gets requests again.
    pub endpoint_cooldown: Duration,
    /// Sampling parameters.
    pub sampling: Sampling,
    /// The server's profile; `None` detects it from `GET /models` (`verify.server = "auto"`).
    pub server: Option<ServerKind>,
    /// Bytes read of one response at most; a longer reply is a failed request.
    pub max_reply_bytes: usize,
    /// Bytes of reply (and of reasoning) kept in an [`Outcome`]: head and tail, the cut
    /// marked.
    pub stored_reply_bytes: usize,
    /// How long [`Client::wait_ready`] waits for a server that is still loading (closed
    /// port, 503 "Loading model").
    pub ready_timeout: Duration,
    /// Prompt tokens a question takes at least (its image and text), for the check of a
    /// server's listed context (`max_model_len`) against `max_tokens` before any work; 0
    /// checks `max_tokens` alone.
    pub min_prompt_tokens: u32,
    /// The first request carries [`crate::answer_schema`] (`verify.answer = "schema"`), with
    /// each server's own mechanism; off, the answer is free text (the paper's).
    pub schema_answer: bool,
}

impl ClientConfig {
    /// The defaults for `base_urls` and `model`: 32 in flight, 180 s timeout, 3 retries,
    /// 0.5–8 s backoff, breaker after 16 failures waiting 60 s, profile detected, 256 KiB
    /// per reply, 16 KiB stored, 300 s for a loading server.
    pub fn new(base_urls: Vec<String>, model: impl Into<String>) -> Self {
        ClientConfig {
            base_urls,
            model: model.into(),
            api_key: None,
            concurrency: 32,
            timeout: Duration::from_secs(180),
            connect_timeout: Duration::from_secs(10),
            retries: 3,
            backoff_base: Duration::from_millis(500),
            backoff_max: Duration::from_secs(8),
            breaker_threshold: 16,
            breaker_wait: Duration::from_secs(60),
            endpoint_cooldown: Duration::from_secs(30),
            sampling: Sampling::greedy(0.0, 1.0, 512, 0),
            server: None,
            max_reply_bytes: 256 * 1024,
            stored_reply_bytes: 16 * 1024,
            ready_timeout: Duration::from_secs(300),
            min_prompt_tokens: 0,
            schema_answer: false,
        }
    }
}

/// The verdict of one question.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// The label fits.
    Correct,
    /// The label does not fit.
    Incorrect,
    /// The model answered but no verdict could be read, even after the follow-up.
    Unparsed,
    /// No answer: the request failed after its retries (or was rejected).
    Failed,
}

/// Tokens the server reports (`usage`), summed over the request and its follow-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Usage {
    /// Prompt tokens.
    pub prompt_tokens: u64,
    /// Completion tokens (reasoning included).
    pub completion_tokens: u64,
    /// Their sum, as reported.
    pub total_tokens: u64,
}

impl Usage {
    fn add(&mut self, v: &Value) {
        let n = |k: &str| v.pointer(&format!("/usage/{k}")).and_then(Value::as_u64).unwrap_or(0);
        self.prompt_tokens += n("prompt_tokens");
        self.completion_tokens += n("completion_tokens");
        self.total_tokens += n("total_tokens");
    }
}

/// The result of one question.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Verdict.
    pub verdict: Verdict,
    /// The reply text (and the follow-up's, if one was asked), at most
    /// `stored_reply_bytes` (head and tail kept).
    pub reply: String,
    /// Reasoning the server returned (its reasoning field, or the text before `</think>`),
    /// bounded the same way. It never decides the verdict.
    pub reasoning: Option<String>,
    /// `finish_reason` of the (last) reply.
    pub finish_reason: Option<String>,
    /// HTTP attempts made, follow-up included.
    pub attempts: u32,
    /// Wall time from the first attempt to the answer.
    pub latency_ms: u64,
    /// Whether the constrained follow-up was needed.
    pub followup: bool,
    /// Why it failed.
    pub error: Option<String>,
    /// The endpoint that answered last.
    pub endpoint: String,
    /// Tokens used (request and follow-up).
    pub usage: Usage,
    /// The profile of the endpoint that answered last.
    pub server: ServerKind,
}

/// What the health check found at one endpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct EndpointHealth {
    /// The URL.
    pub url: String,
    /// The profile used for it (configured, else detected).
    pub server: ServerKind,
    /// The profile `/models` pointed to, whatever was configured.
    pub detected: Option<ServerKind>,
    /// What it lists.
    pub models: Vec<String>,
    /// The listed name that serves the configured model (an alias, `name:latest`…).
    pub serves: Option<String>,
    /// The context it lists (`max_model_len`), in tokens.
    pub max_model_len: Option<u64>,
}

/// What the health check found.
#[derive(Debug, Clone, PartialEq)]
pub struct Health {
    /// Per endpoint that answered.
    pub endpoints: Vec<EndpointHealth>,
}

struct Endpoint {
    url: String,
    failures: AtomicU32,
    down_until: Mutex<Option<Instant>>,
    server: Mutex<ServerKind>,
    /// The listed context in tokens (0: not listed).
    context: AtomicU64,
}

impl Endpoint {
    fn server(&self) -> ServerKind {
        self.server.lock().map(|s| *s).unwrap_or(ServerKind::Openai)
    }
}

/// An OpenAI-compatible verifier client.
pub struct Client {
    http: reqwest::Client,
    cfg: ClientConfig,
    sem: Semaphore,
    endpoints: Vec<Endpoint>,
    next: AtomicUsize,
    consecutive_failures: AtomicU32,
    busy_since: Mutex<Option<Instant>>,
    probe: tokio::sync::Mutex<()>,
    broken: Mutex<Option<VlmError>>,
    in_flight: AtomicUsize,
    sent: AtomicU64,
    rng: AtomicU64,
}

/// One HTTP attempt's result.
enum Attempt {
    Ok(Value),
    Busy(String, Option<Duration>),
    Transient(String, Option<Duration>),
    Fatal(VlmError),
    Rejected(u16, String),
}

/// A request body: the same for every server, or built for the endpoint's profile.
enum Body<'a> {
    Fixed(&'a Value),
    PerServer(&'a (dyn Fn(ServerKind) -> Value + Sync)),
}

/// What the breaker's readiness probe found.
enum Probe {
    Ready,
    Fatal(VlmError),
    /// Not ready yet, and why (for the breaker's message).
    Down(String),
}

/// What a readiness check of one endpoint found.
enum Check {
    Ready(EndpointHealth),
    Waiting(String),
}

impl Client {
    /// A client (no request is sent until [`Client::wait_ready`], [`Client::health`] or
    /// [`Client::verify`]).
    pub fn new(cfg: ClientConfig) -> Result<Self, VlmError> {
        let mut b = reqwest::Client::builder()
            .connect_timeout(cfg.connect_timeout)
            .timeout(cfg.timeout)
            .pool_max_idle_per_host(cfg.concurrency.max(1))
            .tcp_keepalive(Duration::from_secs(30));
        if cfg.base_urls.iter().all(|u| is_loopback(u)) {
            b = b.no_proxy();
        }
        let http = b
            .build()
            .map_err(|e| VlmError::Client { detail: e.to_string(), source: Some(Arc::new(e)) })?;
        let server = cfg.server.unwrap_or(ServerKind::Openai);
        let endpoints = cfg
            .base_urls
            .iter()
            .map(|u| Endpoint {
                url: u.trim_end_matches('/').to_string(),
                failures: AtomicU32::new(0),
                down_until: Mutex::new(None),
                server: Mutex::new(server),
                context: AtomicU64::new(0),
            })
            .collect();
        let seed = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(1)
            | 1;
        Ok(Self {
            http,
            sem: Semaphore::new(cfg.concurrency.max(1)),
            cfg,
            endpoints,
            next: AtomicUsize::new(0),
            consecutive_failures: AtomicU32::new(0),
            busy_since: Mutex::new(None),
            probe: tokio::sync::Mutex::new(()),
            broken: Mutex::new(None),
            in_flight: AtomicUsize::new(0),
            sent: AtomicU64::new(0),
            rng: AtomicU64::new(seed),
        })
    }

    /// Requests waiting for or holding a connection right now.
    pub fn in_flight(&self) -> usize {
        self.in_flight.load(Ordering::Relaxed)
    }

    /// HTTP requests sent so far (retries and follow-ups included).
    pub fn requests_sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }

    fn unit(&self) -> f64 {
        // xorshift: only the backoff delays depend on it, never a result.
        let mut x = self.rng.load(Ordering::Relaxed);
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.rng.store(x, Ordering::Relaxed);
        (x >> 11) as f64 / (1u64 << 53) as f64
    }

    fn backoff(&self, n: u32, retry_after: Option<Duration>) -> Duration {
        policy::backoff(n, self.cfg.backoff_base, self.cfg.backoff_max, self.unit(), retry_after)
    }

    fn pick(&self) -> &Endpoint {
        let n = self.endpoints.len();
        let start = self.next.fetch_add(1, Ordering::Relaxed);
        let now = Instant::now();
        for i in 0..n {
            let e = &self.endpoints[(start + i) % n];
            let down = e.down_until.lock().ok().and_then(|d| *d).is_some_and(|t| t > now);
            if !down {
                return e;
            }
        }
        &self.endpoints[start % n]
    }

    fn auth(&self, rb: reqwest::RequestBuilder) -> reqwest::RequestBuilder {
        match &self.cfg.api_key {
            Some(k) => rb.bearer_auth(k),
            None => rb,
        }
    }

    fn take_down(&self, e: &Endpoint) {
        if let Ok(mut d) = e.down_until.lock() {
            *d = Some(Instant::now() + self.cfg.endpoint_cooldown);
        }
    }
}

// `verify`'s future is `Send`, so callers can spawn it on a multi-threaded runtime: checked
// when the crate compiles (the closure is type-checked, never called).
const _: fn(&Client) = |c| {
    fn is_send<T: Send>(_: &T) {}
    is_send(&c.verify(b"", "image/png", "q"));
};

#[cfg(test)]
mod tests;
