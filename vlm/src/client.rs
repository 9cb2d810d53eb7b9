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

fn error_message(body: &str) -> String {
    let v: Option<Value> = serde_json::from_str(body).ok();
    let msg = v.as_ref().and_then(|v| {
        v.pointer("/error/message")
            .and_then(Value::as_str)
            .or_else(|| v.get("message").and_then(Value::as_str))
            .or_else(|| v.get("error").and_then(Value::as_str))
            .or_else(|| v.get("detail").and_then(Value::as_str))
            .map(str::to_string)
    });
    let text = msg.unwrap_or_else(|| body.trim().to_string());
    let mut t: String = text.chars().take(300).collect();
    if t.is_empty() {
        t = "(empty body)".into();
    }
    t
}

fn is_loopback(url: &str) -> bool {
    let rest = url.split("://").nth(1).unwrap_or("");
    ["127.", "localhost", "[::1]"].iter().any(|p| rest.starts_with(p))
}

/// A refused connection: the port is closed (vLLM and SGLang while loading).
fn refused(err: &reqwest::Error) -> bool {
    let mut src: Option<&(dyn std::error::Error + 'static)> = Some(err);
    while let Some(s) = src {
        if let Some(io) = s.downcast_ref::<std::io::Error>()
            && io.kind() == std::io::ErrorKind::ConnectionRefused
        {
            return true;
        }
        src = s.source();
    }
    false
}

fn transport(err: &reqwest::Error) -> String {
    let kind = if err.is_timeout() {
        "timed out"
    } else if refused(err) {
        "connection refused"
    } else if err.is_connect() {
        "connection failed"
    } else if err.is_body() || err.is_decode() {
        "connection dropped"
    } else {
        "request failed"
    };
    let mut msg = format!("{kind}: {err}");
    let mut src = std::error::Error::source(err);
    while let Some(s) = src {
        msg.push_str(&format!(": {s}"));
        src = s.source();
    }
    msg
}

/// Reads at most `cap` bytes of a body; `true` when there was more (the rest is not read).
async fn read_capped(
    mut resp: reqwest::Response,
    cap: usize,
) -> Result<(Vec<u8>, bool), reqwest::Error> {
    if resp.content_length().is_some_and(|n| n > cap as u64) {
        return Ok((Vec::new(), true));
    }
    let mut buf = Vec::new();
    while let Some(chunk) = resp.chunk().await? {
        if buf.len() + chunk.len() > cap {
            buf.extend_from_slice(&chunk[..cap - buf.len()]);
            return Ok((buf, true));
        }
        buf.extend_from_slice(&chunk);
    }
    Ok((buf, false))
}

/// `(content, reasoning field, finish_reason)` of the first choice, whatever the server
/// calls its reasoning (`reasoning`: vLLM, Ollama; `reasoning_content`: SGLang,
/// llama-server, older vLLM; `thinking`: Ollama's native API).
fn message(v: &Value) -> (Option<String>, Option<String>, Option<String>) {
    let m = v.pointer("/choices/0/message");
    let text = |k: &str| {
        m.and_then(|m| m.get(k))
            .and_then(Value::as_str)
            .filter(|s| !s.is_empty())
            .map(str::to_string)
    };
    let content = m
        .and_then(|m| m.get("content"))
        .and_then(Value::as_str)
        .or_else(|| v.pointer("/choices/0/text").and_then(Value::as_str))
        .map(str::to_string);
    let reasoning =
        text("reasoning").or_else(|| text("reasoning_content")).or_else(|| text("thinking"));
    let finish = v.pointer("/choices/0/finish_reason").and_then(Value::as_str).map(str::to_string);
    (content, reasoning, finish)
}

/// Reasoning inline in `content` (`…</think>`, or an unclosed `<think>`).
fn inline_reasoning(content: &str) -> Option<&str> {
    match content.rfind("</think>") {
        Some(i) => Some(content[..i].trim_start_matches("<think>")),
        None => content.find("<think>").map(|i| &content[i + "<think>".len()..]),
    }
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

    /// Checks every endpoint once: reachable, its profile, and serving the configured model.
    /// With several endpoints, those not answering are left out for now (and retried later)
    /// as long as one answers; a model that is not served where listed is always an error.
    pub async fn health(&self) -> Result<Health, VlmError> {
        let mut out = Vec::new();
        let mut first_err = None;
        for e in &self.endpoints {
            let err = match self.check_endpoint(e).await {
                Ok(Check::Ready(h)) => {
                    out.push(h);
                    continue;
                }
                Ok(Check::Waiting(last)) => {
                    VlmError::NotReady { url: e.url.clone(), waited_s: 0.0, last }
                }
                Err(err @ (VlmError::Unreachable { .. } | VlmError::NotReady { .. })) => err,
                Err(err) => return Err(err),
            };
            if self.endpoints.len() == 1 {
                return Err(err);
            }
            self.take_down(e);
            first_err.get_or_insert(err);
        }
        match (out.is_empty(), first_err) {
            (true, Some(err)) => Err(err),
            _ => Ok(Health { endpoints: out }),
        }
    }

    /// Waits until the servers are ready: a closed port (vLLM, SGLang loading) or a 503 on
    /// `/models` (llama-server's "Loading model") is waited for up to `ready_timeout`, with
    /// `on_wait` told about it every 10 s; anything else is answered at once as
    /// [`Client::health`] does. With several endpoints the wait ends as soon as one is
    /// ready: the others are left out for `endpoint_cooldown` and then tried again.
    pub async fn wait_ready(&self, mut on_wait: impl FnMut(&str)) -> Result<Health, VlmError> {
        let started = Instant::now();
        let mut told: Option<Instant> = None;
        let mut pause = Duration::from_millis(250);
        loop {
            let mut ready = Vec::new();
            let mut waiting = Vec::new();
            let mut unreachable = None;
            for e in &self.endpoints {
                match self.check_endpoint(e).await {
                    Ok(Check::Ready(h)) => ready.push(h),
                    Ok(Check::Waiting(why)) => waiting.push((e, why)),
                    Err(err @ VlmError::Unreachable { .. }) if self.endpoints.len() > 1 => {
                        self.take_down(e);
                        unreachable.get_or_insert(err);
                    }
                    Err(err) => return Err(err),
                }
            }
            let waited = started.elapsed();
            let Some((e, why)) = waiting.first() else {
                return match (ready.is_empty(), unreachable) {
                    (true, Some(err)) => Err(err),
                    _ => Ok(Health { endpoints: ready }),
                };
            };
            if !ready.is_empty() {
                // Start on the endpoints that are ready; the others (still loading, or dead)
                // are left out for the cooldown and then get requests again, so one that
                // comes up later joins and a dead one never stalls the start.
                for (e, why) in &waiting {
                    self.take_down(e);
                    on_wait(&format!(
                        "starting on {} of {} VLM endpoint(s); {} is not ready ({why}): tried again every {:.0} s",
                        ready.len(),
                        self.endpoints.len(),
                        e.url,
                        self.cfg.endpoint_cooldown.as_secs_f64()
                    ));
                }
                return Ok(Health { endpoints: ready });
            }
            if waited >= self.cfg.ready_timeout {
                if ready.is_empty() {
                    return Err(VlmError::NotReady {
                        url: e.url.clone(),
                        waited_s: waited.as_secs_f64(),
                        last: why.clone(),
                    });
                }
                for (e, _) in &waiting {
                    self.take_down(e);
                }
                return Ok(Health { endpoints: ready });
            }
            if told.is_none_or(|t| t.elapsed() >= Duration::from_secs(10)) {
                on_wait(&format!(
                    "waiting for the VLM server at {}: {why} ({:.0} s of {:.0} s)",
                    e.url,
                    waited.as_secs_f64(),
                    self.cfg.ready_timeout.as_secs_f64()
                ));
                told = Some(Instant::now());
            }
            tokio::time::sleep(pause.min(self.cfg.ready_timeout.saturating_sub(waited))).await;
            pause = (pause * 2).min(Duration::from_secs(5));
        }
    }

    async fn get(&self, url: &str) -> Result<(u16, String), reqwest::Error> {
        let resp = self
            .auth(self.http.get(url))
            .timeout(self.cfg.connect_timeout.max(Duration::from_secs(5)) * 2)
            .send()
            .await?;
        let status = resp.status().as_u16();
        let (bytes, _) = read_capped(resp, self.cfg.max_reply_bytes).await?;
        Ok((status, String::from_utf8_lossy(&bytes).into_owned()))
    }

    /// Whether the server behind `url` is Ollama: its native `/api/version` answers.
    async fn is_ollama(&self, url: &str) -> bool {
        let probe = format!("{}/api/version", ServerKind::native_root(url));
        match self.get(&probe).await {
            Ok((200, body)) => serde_json::from_str::<Value>(&body)
                .ok()
                .is_some_and(|v| v.get("version").is_some()),
            _ => false,
        }
    }

    async fn check_endpoint(&self, e: &Endpoint) -> Result<Check, VlmError> {
        let url = format!("{}/models", e.url);
        let (status, body) = match self.get(&url).await {
            Ok(r) => r,
            Err(err) if refused(&err) => {
                return Ok(Check::Waiting("connection refused (still loading?)".into()));
            }
            Err(err) => {
                return Err(VlmError::Unreachable {
                    url: e.url.clone(),
                    detail: transport(&err),
                    source: Some(Arc::new(err)),
                });
            }
        };
        match status {
            200 => {}
            401 | 403 => {
                return Err(VlmError::Unauthorized {
                    url: e.url.clone(),
                    status,
                    message: error_message(&body),
                });
            }
            404 => {
                let hint = if e.url.ends_with("/v1") {
                    "is this an OpenAI-compatible server? verify.base_url should be its API root, e.g. http://host:8000/v1".to_string()
                } else {
                    format!("is verify.base_url missing /v1? (try {}/v1)", e.url)
                };
                return Err(VlmError::WrongBaseUrl {
                    url: e.url.clone(),
                    what: "GET /models".into(),
                    message: error_message(&body),
                    hint,
                });
            }
            502..=504 => {
                return Ok(Check::Waiting(format!("HTTP {status}: {}", error_message(&body))));
            }
            // A server without /models: the first request will tell.
            _ => {
                let server = self.cfg.server.unwrap_or(ServerKind::Openai);
                if let Ok(mut s) = e.server.lock() {
                    *s = server;
                }
                return Ok(Check::Ready(EndpointHealth {
                    url: e.url.clone(),
                    server,
                    detected: None,
                    models: Vec::new(),
                    serves: None,
                    max_model_len: None,
                }));
            }
        }
        let listing = Listing::parse(&serde_json::from_str(&body).unwrap_or(Value::Null));
        let mut detected = listing.owned_by.as_deref().and_then(ServerKind::from_owned_by);
        if detected.is_none() && self.cfg.server.is_none_or(|s| s == ServerKind::Ollama) {
            detected = self.is_ollama(&e.url).await.then_some(ServerKind::Ollama);
        }
        let server = self.cfg.server.or(detected).unwrap_or(ServerKind::Openai);
        if let Ok(mut s) = e.server.lock() {
            *s = server;
        }
        if let Some(mods) = &listing.input_modalities
            && !mods.iter().any(|m| m == "image")
        {
            return Err(VlmError::ImagesUnsupported {
                url: e.url.clone(),
                message: format!("its /models lists input modalities [{}]", mods.join(", ")),
            });
        }
        let serves = listing.serves(server, &self.cfg.model);
        // A server that lists models must list ours; one that lists none is given the
        // benefit of the doubt (the first request will tell).
        if !listing.ids.is_empty() && serves.is_none() {
            let mut available = listing.names();
            if listing.roots.contains(&self.cfg.model) {
                available.push_str(&format!(
                    "; `{}` is the model path, requests must use the served name",
                    self.cfg.model
                ));
            }
            return Err(VlmError::ModelNotFound {
                model: self.cfg.model.clone(),
                url: e.url.clone(),
                available,
            });
        }
        if let Some(len) = listing.max_model_len {
            e.context.store(len, Ordering::SeqCst);
            let needed = self.needed_context();
            if len < needed {
                return Err(VlmError::ContextTooSmall {
                    url: e.url.clone(),
                    detail: format!(
                        "its /models lists max_model_len {len}, and one question needs at least {needed} tokens ({} for verify.max_tokens, about {} for the crop and the question)",
                        self.cfg.sampling.max_tokens, self.cfg.min_prompt_tokens
                    ),
                    needed,
                });
            }
        }
        Ok(Check::Ready(EndpointHealth {
            url: e.url.clone(),
            server,
            detected,
            models: listing.ids,
            serves,
            max_model_len: listing.max_model_len,
        }))
    }

    /// Readiness, not just liveness: `/models` answers and a tiny request carrying an image
    /// is not refused with 429/5xx (a server whose engine died can still list its models;
    /// one started without vision answers text but not images).
    async fn probe_ready(&self) -> Probe {
        match self.health().await {
            Ok(_) => {}
            Err(VlmError::Unreachable { url, detail, .. }) => {
                return Probe::Down(format!("{url} is unreachable: {detail}"));
            }
            Err(VlmError::NotReady { url, last, .. }) => {
                return Probe::Down(format!("{url} does not answer: {last}"));
            }
            Err(e) => return Probe::Fatal(e),
        }
        let body = probe_body(&self.cfg.model);
        let e = self.pick();
        match self.attempt(e, &body).await {
            Attempt::Ok(_) | Attempt::Rejected(..) => Probe::Ready,
            Attempt::Fatal(err) => Probe::Fatal(err),
            Attempt::Busy(msg, _) | Attempt::Transient(msg, _) => {
                Probe::Down(format!("it lists its models but still fails requests ({msg})"))
            }
        }
    }

    /// Tokens one question needs at least: its `max_tokens` and its prompt.
    fn needed_context(&self) -> u64 {
        u64::from(self.cfg.sampling.max_tokens) + u64::from(self.cfg.min_prompt_tokens)
    }

    /// The smallest context an endpoint lists (`None`: none lists one).
    fn listed_context(&self) -> Option<u64> {
        self.endpoints.iter().map(|e| e.context.load(Ordering::SeqCst)).filter(|&n| n > 0).min()
    }

    async fn attempt(&self, e: &Endpoint, body: &Value) -> Attempt {
        let url = format!("{}/chat/completions", e.url);
        self.sent.fetch_add(1, Ordering::Relaxed);
        let resp = match self.auth(self.http.post(&url).json(body)).send().await {
            Ok(r) => r,
            Err(err) => return Attempt::Transient(transport(&err), None),
        };
        let status = resp.status().as_u16();
        let after = resp
            .headers()
            .get(reqwest::header::RETRY_AFTER)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| policy::retry_after(v, SystemTime::now()));
        let cap = self.cfg.max_reply_bytes;
        let (bytes, over) = match read_capped(resp, cap).await {
            Ok(r) => r,
            Err(err) => {
                return Attempt::Transient(
                    format!("reading the response: {}", transport(&err)),
                    None,
                );
            }
        };
        let text = String::from_utf8_lossy(&bytes);
        // Only an error's body needs its message (a reply is parsed once, below).
        let message =
            if (200..300).contains(&status) { String::new() } else { error_message(&text) };
        match policy::classify(status, &message) {
            Disposition::Success if over => Attempt::Rejected(
                0,
                format!("reply longer than {cap} bytes (verify.max_reply_bytes); not retried"),
            ),
            Disposition::Success => match serde_json::from_str::<Value>(&text) {
                Ok(v) if v.pointer("/choices/0").is_some() => Attempt::Ok(v),
                Ok(_) => Attempt::Transient(
                    format!("response without choices: {}", error_message(&text)),
                    None,
                ),
                Err(err) => Attempt::Transient(format!("malformed JSON response ({err})"), None),
            },
            Disposition::Busy => Attempt::Busy(format!("HTTP {status}: {message}"), after),
            Disposition::Transient => Attempt::Transient(format!("HTTP {status}: {message}"), after),
            Disposition::Unauthorized => {
                Attempt::Fatal(VlmError::Unauthorized { url: e.url.clone(), status, message })
            }
            Disposition::ModelNotFound => Attempt::Fatal(VlmError::ModelNotFound {
                model: self.cfg.model.clone(),
                url: e.url.clone(),
                available: message,
            }),
            Disposition::WrongRoute => Attempt::Fatal(VlmError::WrongBaseUrl {
                url: e.url.clone(),
                what: "POST /chat/completions".into(),
                message,
                hint: "verify.base_url must be the API root that serves /chat/completions (usually ending in /v1)".into(),
            }),
            Disposition::ImagesUnsupported => {
                Attempt::Fatal(VlmError::ImagesUnsupported { url: e.url.clone(), message })
            }
            Disposition::ContextLength => Attempt::Fatal(VlmError::ContextTooSmall {
                url: e.url.clone(),
                detail: format!("it refused a request with {status} ({message})"),
                needed: self.needed_context(),
            }),
            Disposition::Rejected => Attempt::Rejected(status, message),
        }
    }

    fn note_failure(&self, e: &Endpoint) {
        self.consecutive_failures.fetch_add(1, Ordering::SeqCst);
        let f = e.failures.fetch_add(1, Ordering::SeqCst) + 1;
        if self.endpoints.len() > 1 && f >= 3 {
            self.take_down(e);
            e.failures.store(0, Ordering::SeqCst);
        }
    }

    /// A busy endpoint among several is left out for a while like a failing one, so the
    /// others get its work; it does not count towards the breaker.
    fn note_busy(&self, e: &Endpoint) {
        let f = e.failures.fetch_add(1, Ordering::SeqCst) + 1;
        if self.endpoints.len() > 1 && f >= 3 {
            self.take_down(e);
            e.failures.store(0, Ordering::SeqCst);
        }
    }

    fn note_success(&self, e: &Endpoint) {
        self.consecutive_failures.store(0, Ordering::SeqCst);
        if let Ok(mut b) = self.busy_since.lock() {
            *b = None;
        }
        e.failures.store(0, Ordering::SeqCst);
        if let Ok(mut d) = e.down_until.lock() {
            *d = None;
        }
    }

    fn all_urls(&self) -> String {
        self.endpoints.iter().map(|e| e.url.clone()).collect::<Vec<_>>().join(", ")
    }

    fn break_with(&self, err: VlmError) -> VlmError {
        if let Ok(mut b) = self.broken.lock() {
            b.get_or_insert(err.clone());
        }
        err
    }

    /// A busy answer: how long the server has answered nothing but busy, and whether that
    /// is past the breaker's wait.
    fn busy_for(&self) -> Duration {
        let Ok(mut b) = self.busy_since.lock() else { return Duration::ZERO };
        b.get_or_insert_with(Instant::now).elapsed()
    }

    /// While the breaker is open, one task probes the server until it recovers; the others
    /// wait. Gives up (fatally) after `breaker_wait`.
    async fn wait_if_open(&self) -> Result<(), VlmError> {
        if let Some(err) = self.broken.lock().ok().and_then(|b| b.clone()) {
            return Err(err);
        }
        if self.consecutive_failures.load(Ordering::SeqCst) < self.cfg.breaker_threshold {
            return Ok(());
        }
        let _guard = self.probe.lock().await;
        if let Some(err) = self.broken.lock().ok().and_then(|b| b.clone()) {
            return Err(err);
        }
        if self.consecutive_failures.load(Ordering::SeqCst) < self.cfg.breaker_threshold {
            return Ok(());
        }
        let started = Instant::now();
        let mut k = 1;
        let mut last = String::from("no probe yet");
        while started.elapsed() < self.cfg.breaker_wait {
            match self.probe_ready().await {
                Probe::Ready => {
                    self.consecutive_failures.store(0, Ordering::SeqCst);
                    return Ok(());
                }
                Probe::Fatal(fatal) => return Err(self.break_with(fatal)),
                Probe::Down(why) => last = why,
            }
            tokio::time::sleep(self.backoff(k, None)).await;
            k += 1;
        }
        Err(self.break_with(VlmError::BreakerOpen {
            url: self.all_urls(),
            failures: self.consecutive_failures.load(Ordering::SeqCst),
            waited_s: started.elapsed().as_secs_f64(),
            last,
        }))
    }

    /// One request with its retries: the response and the endpoint's profile, or why not.
    /// `Err` only when no later request can succeed either.
    async fn send(
        &self,
        body: Body<'_>,
        attempts: &mut u32,
        last_endpoint: &mut (String, ServerKind),
    ) -> Result<Result<Value, (u16, String)>, VlmError> {
        let (mut failures, mut busy) = (0u32, 0u32);
        loop {
            self.wait_if_open().await?;
            let e = self.pick();
            let server = e.server();
            *last_endpoint = (e.url.clone(), server);
            *attempts += 1;
            let built;
            let body = match &body {
                Body::Fixed(v) => *v,
                Body::PerServer(f) => {
                    built = f(server);
                    &built
                }
            };
            match self.attempt(e, body).await {
                Attempt::Ok(v) => {
                    self.note_success(e);
                    return Ok(Ok(v));
                }
                Attempt::Fatal(err) => return Err(self.break_with(err)),
                Attempt::Rejected(status, msg) => return Ok(Err((status, msg))),
                Attempt::Busy(msg, after) => {
                    self.note_busy(e);
                    let for_ = self.busy_for();
                    if for_ > self.cfg.breaker_wait {
                        return Err(self.break_with(VlmError::Overloaded {
                            url: self.all_urls(),
                            waited_s: for_.as_secs_f64(),
                            last: msg,
                        }));
                    }
                    busy += 1;
                    tokio::time::sleep(self.backoff(busy, after)).await;
                }
                Attempt::Transient(msg, after) => {
                    self.note_failure(e);
                    failures += 1;
                    if failures > self.cfg.retries {
                        return Ok(Err((0, format!("{failures} attempts failed; last: {msg}"))));
                    }
                    tokio::time::sleep(self.backoff(failures, after)).await;
                }
            }
        }
    }

    /// Asks `question` about `image`; never turns a failure into a verdict.
    pub async fn verify(
        &self,
        image: &[u8],
        mime: &str,
        question: &str,
    ) -> Result<Outcome, VlmError> {
        self.in_flight.fetch_add(1, Ordering::Relaxed);
        let permit = self.sem.acquire().await;
        let result = self.verify_inner(image, mime, question).await;
        drop(permit);
        self.in_flight.fetch_sub(1, Ordering::Relaxed);
        result
    }

    async fn verify_inner(
        &self,
        image: &[u8],
        mime: &str,
        question: &str,
    ) -> Result<Outcome, VlmError> {
        let started = Instant::now();
        let keep = self.cfg.stored_reply_bytes;
        let body = chat_body(&self.cfg.model, image, mime, question, &self.cfg.sampling);
        let mut attempts = 0;
        let mut endpoint = (String::new(), self.cfg.server.unwrap_or(ServerKind::Openai));
        let mut usage = Usage::default();
        let outcome = |verdict, reply: String, attempts, endpoint: (String, ServerKind)| Outcome {
            verdict,
            reply: bound_text(&reply, keep),
            reasoning: None,
            finish_reason: None,
            attempts,
            latency_ms: started.elapsed().as_millis() as u64,
            followup: false,
            error: None,
            endpoint: endpoint.0,
            usage: Usage::default(),
            server: endpoint.1,
        };
        let failed = |what: (u16, String)| {
            if what.0 == 0 { what.1 } else { format!("HTTP {}: {}", what.0, what.1) }
        };
        let with_schema = |server: ServerKind| {
            let mut b = body.clone();
            server.apply_answer_schema(&mut b);
            b
        };
        let first =
            if self.cfg.schema_answer { Body::PerServer(&with_schema) } else { Body::Fixed(&body) };
        let v = match self.send(first, &mut attempts, &mut endpoint).await? {
            Ok(v) => v,
            Err(why) => {
                return Ok(Outcome {
                    error: Some(failed(why)),
                    ..outcome(Verdict::Failed, String::new(), attempts, endpoint)
                });
            }
        };
        usage.add(&v);
        // vLLM does not refuse a prompt that leaves less than max_tokens of its context: it
        // cuts the completion to what is left. The configured reply length cannot be had,
        // and every question is about as long, so the run stops with the reason.
        let max_tokens = u64::from(self.cfg.sampling.max_tokens);
        if let Some(ctx) = self.listed_context()
            && usage.prompt_tokens > 0
            && usage.prompt_tokens + max_tokens > ctx
        {
            let p = usage.prompt_tokens;
            return Err(self.break_with(VlmError::ContextTooSmall {
                url: endpoint.0.clone(),
                detail: format!(
                    "a question took {p} prompt tokens (the crop and the question), which with verify.max_tokens {max_tokens} makes {}, more than the max_model_len {ctx} it lists (it would cut the replies short)",
                    p + max_tokens
                ),
                needed: p + max_tokens,
            }));
        }
        let (content, field, finish) = message(&v);
        let text = content.clone().unwrap_or_default();
        let reasoning = field.clone().or_else(|| inline_reasoning(&text).map(str::to_string));
        let thinking = reasoning.is_some();
        let truncated = finish.as_deref() == Some("length");
        // Only the final answer decides, and a cut-off answer decides nothing.
        let mut parsed =
            if truncated { Parsed::Unparsed } else { parse_verdict(content.as_deref()) };
        let mut reply = text.clone();
        let mut finish_reason = finish;
        let mut followup = false;
        if parsed == Parsed::Unparsed {
            let answer = answer_text(&text).map(str::trim).unwrap_or("");
            let sampling = &self.cfg.sampling;
            // The follow-up must fit where the first request did: it resends the image and
            // the question, so only the tail of the reply (where a verdict would be) goes
            // with it, within what the context leaves (see `followup_room`).
            let room = match (self.listed_context(), usage.prompt_tokens) {
                (Some(ctx), p) if p > 0 => u32::try_from(ctx.saturating_sub(p)).unwrap_or(u32::MAX),
                _ => sampling.max_tokens,
            };
            let (prior_bytes, budget) = followup_room(room, sampling.max_tokens, thinking);
            let prior = if answer.is_empty() {
                tail_text(reasoning.as_deref().unwrap_or(""), prior_bytes.min(keep))
            } else {
                tail_text(answer, prior_bytes.min(keep))
            };
            let fb = |server| followup_body(&body, &prior, sampling, server, budget);
            // Where not even one word fits beside the prompt, no follow-up is asked.
            followup = budget > 0;
            if followup {
                match self.send(Body::PerServer(&fb), &mut attempts, &mut endpoint).await? {
                    Ok(v2) => {
                        usage.add(&v2);
                        let (c2, _, f2) = message(&v2);
                        parsed = if f2.as_deref() == Some("length") {
                            Parsed::Unparsed
                        } else {
                            parse_verdict(c2.as_deref())
                        };
                        reply.push_str("\n[follow-up] ");
                        reply.push_str(c2.as_deref().unwrap_or(""));
                        finish_reason = f2;
                    }
                    Err(why) => {
                        return Ok(Outcome {
                            error: Some(format!("follow-up: {}", failed(why))),
                            reasoning: reasoning.map(|r| bound_text(&r, keep)),
                            usage,
                            ..outcome(Verdict::Failed, reply, attempts, endpoint)
                        });
                    }
                }
            }
        }
        let verdict = match parsed {
            Parsed::Correct => Verdict::Correct,
            Parsed::Incorrect => Verdict::Incorrect,
            Parsed::Unparsed => Verdict::Unparsed,
        };
        Ok(Outcome {
            reasoning: reasoning.map(|r| bound_text(&r, keep)),
            finish_reason,
            followup,
            usage,
            ..outcome(verdict, reply, attempts, endpoint)
        })
    }
}

// `verify`'s future is `Send`, so callers can spawn it on a multi-threaded runtime: checked
// when the crate compiles (the closure is type-checked, never called).
const _: fn(&Client) = |c| {
    fn is_send<T: Send>(_: &T) {}
    is_send(&c.verify(b"", "image/png", "q"));
};

pub(crate) mod choose;
#[cfg(test)]
mod tests;
