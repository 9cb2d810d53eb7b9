//! The client: bounded concurrency, retries with jittered exponential backoff honouring
//! `Retry-After`, a health and model check, a circuit breaker, and the constrained follow-up.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use serde_json::Value;
use tokio::sync::Semaphore;

use crate::error::VlmError;
use crate::parse::{Parsed, parse_verdict};
use crate::request::{Constraint, Sampling, chat_body, followup_body};

/// Client settings.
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
    /// Retries after the first attempt.
    pub retries: u32,
    /// First backoff delay.
    pub backoff_base: Duration,
    /// Longest backoff delay (also the cap on `Retry-After`).
    pub backoff_max: Duration,
    /// Consecutive failed attempts that open the circuit breaker.
    pub breaker_threshold: u32,
    /// How long an open breaker waits for the server to recover before giving up.
    pub breaker_wait: Duration,
    /// With several endpoints: how long one that failed three times in a row (or did not
    /// answer the health check) is left out before it gets requests again.
    pub endpoint_cooldown: Duration,
    /// Sampling parameters.
    pub sampling: Sampling,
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

/// The result of one question.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Verdict.
    pub verdict: Verdict,
    /// The full reply text (and the follow-up's, if one was asked).
    pub reply: String,
    /// Reasoning text the server returned separately, if any.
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
}

/// What the health check found.
#[derive(Debug, Clone, PartialEq)]
pub struct Health {
    /// Per endpoint: URL and the models it lists.
    pub endpoints: Vec<(String, Vec<String>)>,
}

struct Endpoint {
    url: String,
    failures: AtomicU32,
    down_until: Mutex<Option<Instant>>,
}

/// An OpenAI-compatible verifier client.
pub struct Client {
    http: reqwest::Client,
    cfg: ClientConfig,
    sem: Semaphore,
    endpoints: Vec<Endpoint>,
    next: AtomicUsize,
    consecutive_failures: AtomicU32,
    probe: tokio::sync::Mutex<()>,
    broken: Mutex<Option<VlmError>>,
    constraint: Mutex<Constraint>,
    in_flight: AtomicUsize,
    sent: AtomicU64,
    rng: AtomicU64,
}

enum Attempt {
    Ok(Value),
    Retry(String, Option<Duration>),
    Fatal(VlmError),
    Rejected(u16, String),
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

fn retry_after(resp: &reqwest::Response) -> Option<Duration> {
    let v = resp.headers().get(reqwest::header::RETRY_AFTER)?.to_str().ok()?;
    let secs: f64 = v.trim().parse().ok()?;
    (secs >= 0.0 && secs.is_finite()).then(|| Duration::from_secs_f64(secs))
}

fn is_loopback(url: &str) -> bool {
    let rest = url.split("://").nth(1).unwrap_or("");
    ["127.", "localhost", "[::1]"].iter().any(|p| rest.starts_with(p))
}

impl Client {
    /// A client (no request is sent until [`Client::health`] or [`Client::verify`]).
    pub fn new(cfg: ClientConfig) -> Result<Self, VlmError> {
        let mut b = reqwest::Client::builder()
            .connect_timeout(cfg.connect_timeout)
            .timeout(cfg.timeout)
            .pool_max_idle_per_host(cfg.concurrency.max(1))
            .tcp_keepalive(Duration::from_secs(30));
        if cfg.base_urls.iter().all(|u| is_loopback(u)) {
            b = b.no_proxy();
        }
        let http = b.build().map_err(|e| VlmError::Unreachable {
            url: cfg.base_urls.join(", "),
            detail: e.to_string(),
        })?;
        let endpoints = cfg
            .base_urls
            .iter()
            .map(|u| Endpoint {
                url: u.trim_end_matches('/').to_string(),
                failures: AtomicU32::new(0),
                down_until: Mutex::new(None),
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
            probe: tokio::sync::Mutex::new(()),
            broken: Mutex::new(None),
            constraint: Mutex::new(Constraint::Choice),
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

    fn jitter(&self) -> f64 {
        // xorshift: only the backoff delays depend on it, never a result.
        let mut x = self.rng.load(Ordering::Relaxed);
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.rng.store(x, Ordering::Relaxed);
        0.75 + 0.25 * ((x >> 11) as f64 / (1u64 << 53) as f64)
    }

    fn backoff(&self, attempt: u32, retry_after: Option<Duration>) -> Duration {
        let exp = self.cfg.backoff_base.as_secs_f64() * 2f64.powi(attempt.saturating_sub(1) as i32);
        let d = exp.min(self.cfg.backoff_max.as_secs_f64()) * self.jitter();
        match retry_after {
            Some(r) => r.min(self.cfg.backoff_max.max(Duration::from_secs(60))),
            None => Duration::from_secs_f64(d),
        }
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

    /// Checks every endpoint: reachable, and serving the configured model. With several
    /// endpoints, unreachable ones are taken out for now (and retried later) as long as one
    /// answers; a model that is not served anywhere listed is always an error.
    pub async fn health(&self) -> Result<Health, VlmError> {
        let mut out = Vec::new();
        let mut unreachable = None;
        for e in &self.endpoints {
            match self.check_endpoint(e).await {
                Ok(models) => out.push((e.url.clone(), models)),
                Err(err @ VlmError::Unreachable { .. }) if self.endpoints.len() > 1 => {
                    if let Ok(mut d) = e.down_until.lock() {
                        *d = Some(Instant::now() + self.cfg.endpoint_cooldown);
                    }
                    unreachable.get_or_insert(err);
                }
                Err(err) => return Err(err),
            }
        }
        match (out.is_empty(), unreachable) {
            (true, Some(err)) => Err(err),
            _ => Ok(Health { endpoints: out }),
        }
    }

    async fn check_endpoint(&self, e: &Endpoint) -> Result<Vec<String>, VlmError> {
        let url = format!("{}/models", e.url);
        let resp = self
            .auth(self.http.get(&url))
            .timeout(self.cfg.connect_timeout.max(Duration::from_secs(5)) * 2)
            .send()
            .await
            .map_err(|err| VlmError::Unreachable { url: e.url.clone(), detail: transport(&err) })?;
        let status = resp.status().as_u16();
        let body = resp.text().await.unwrap_or_default();
        match status {
            200 => {
                let v: Value = serde_json::from_str(&body).unwrap_or(Value::Null);
                let models: Vec<String> = v
                    .get("data")
                    .or_else(|| v.get("models"))
                    .and_then(Value::as_array)
                    .map(|a| {
                        a.iter()
                            .filter_map(|m| {
                                m.get("id")
                                    .or_else(|| m.get("name"))
                                    .or_else(|| m.get("model"))
                                    .and_then(Value::as_str)
                            })
                            .map(str::to_string)
                            .collect()
                    })
                    .unwrap_or_default();
                // A server that lists models must list ours; one that lists none is given
                // the benefit of the doubt (the first request will tell).
                if !models.is_empty() && !models.iter().any(|m| m == &self.cfg.model) {
                    return Err(VlmError::ModelNotFound {
                        model: self.cfg.model.clone(),
                        url: e.url.clone(),
                        available: models.join(", "),
                    });
                }
                Ok(models)
            }
            401 | 403 => Err(VlmError::Unauthorized {
                url: e.url.clone(),
                status,
                message: error_message(&body),
            }),
            // Loading (llama.cpp, vLLM starting) or an endpoint without /models.
            _ => Ok(Vec::new()),
        }
    }

    /// Readiness, not just liveness: `/models` answers and a tiny text request is not
    /// refused with 429/5xx (a server whose engine died can still list its models).
    async fn probe_ready(&self) -> Result<(), Option<VlmError>> {
        match self.health().await {
            Ok(_) => {}
            Err(VlmError::Unreachable { .. }) => return Err(None),
            Err(e) => return Err(Some(e)),
        }
        let body = serde_json::json!({
            "model": self.cfg.model,
            "messages": [{"role": "user", "content": "Reply with one word: ready"}],
            "max_tokens": 1, "temperature": 0.0, "stream": false,
        });
        let e = self.pick();
        match self.attempt(e, &body).await {
            Attempt::Ok(_) | Attempt::Rejected(..) => Ok(()),
            Attempt::Fatal(err) => Err(Some(err)),
            Attempt::Retry(..) => Err(None),
        }
    }

    async fn attempt(&self, e: &Endpoint, body: &Value) -> Attempt {
        let url = format!("{}/chat/completions", e.url);
        self.sent.fetch_add(1, Ordering::Relaxed);
        let resp = match self.auth(self.http.post(&url).json(body)).send().await {
            Ok(r) => r,
            Err(err) => return Attempt::Retry(transport(&err), None),
        };
        let status = resp.status().as_u16();
        let after = retry_after(&resp);
        let text = match resp.text().await {
            Ok(t) => t,
            Err(err) => {
                return Attempt::Retry(format!("reading the response: {}", transport(&err)), None);
            }
        };
        match status {
            200..=299 => match serde_json::from_str::<Value>(&text) {
                Ok(v) if v.pointer("/choices/0").is_some() => Attempt::Ok(v),
                Ok(_) => Attempt::Retry(
                    format!("response without choices: {}", error_message(&text)),
                    None,
                ),
                Err(err) => Attempt::Retry(format!("malformed JSON response ({err})"), None),
            },
            401 | 403 => Attempt::Fatal(VlmError::Unauthorized {
                url: e.url.clone(),
                status,
                message: error_message(&text),
            }),
            404 => Attempt::Fatal(VlmError::ModelNotFound {
                model: self.cfg.model.clone(),
                url: e.url.clone(),
                available: error_message(&text),
            }),
            408 | 409 | 429 | 500..=599 => {
                Attempt::Retry(format!("HTTP {status}: {}", error_message(&text)), after)
            }
            _ => Attempt::Rejected(status, error_message(&text)),
        }
    }

    fn note_failure(&self, e: &Endpoint) {
        self.consecutive_failures.fetch_add(1, Ordering::SeqCst);
        let f = e.failures.fetch_add(1, Ordering::SeqCst) + 1;
        if self.endpoints.len() > 1 && f >= 3 {
            if let Ok(mut d) = e.down_until.lock() {
                *d = Some(Instant::now() + self.cfg.endpoint_cooldown);
            }
            e.failures.store(0, Ordering::SeqCst);
        }
    }

    fn note_success(&self, e: &Endpoint) {
        self.consecutive_failures.store(0, Ordering::SeqCst);
        e.failures.store(0, Ordering::SeqCst);
        if let Ok(mut d) = e.down_until.lock() {
            *d = None;
        }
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
                Ok(()) => {
                    self.consecutive_failures.store(0, Ordering::SeqCst);
                    return Ok(());
                }
                Err(Some(fatal)) => return Err(fatal),
                Err(None) => last = "the server still fails requests".into(),
            }
            tokio::time::sleep(self.backoff(k, None)).await;
            k += 1;
        }
        let err = VlmError::BreakerOpen {
            url: self.endpoints.iter().map(|e| e.url.clone()).collect::<Vec<_>>().join(", "),
            failures: self.consecutive_failures.load(Ordering::SeqCst),
            waited_s: started.elapsed().as_secs_f64(),
            last,
        };
        if let Ok(mut b) = self.broken.lock() {
            *b = Some(err.clone());
        }
        Err(err)
    }

    /// One request with its retries: the response, or why not. `Err` only when no later
    /// request can succeed either.
    async fn send(
        &self,
        body: &Value,
        attempts: &mut u32,
        last_endpoint: &mut String,
    ) -> Result<Result<Value, (u16, String)>, VlmError> {
        let mut last = String::new();
        for n in 1..=self.cfg.retries + 1 {
            self.wait_if_open().await?;
            let e = self.pick();
            *last_endpoint = e.url.clone();
            *attempts += 1;
            match self.attempt(e, body).await {
                Attempt::Ok(v) => {
                    self.note_success(e);
                    return Ok(Ok(v));
                }
                Attempt::Fatal(err) => return Err(err),
                Attempt::Rejected(status, msg) => return Ok(Err((status, msg))),
                Attempt::Retry(msg, after) => {
                    self.note_failure(e);
                    last = msg;
                    if n <= self.cfg.retries {
                        tokio::time::sleep(self.backoff(n, after)).await;
                    }
                }
            }
        }
        Ok(Err((0, format!("{} attempts failed; last: {last}", self.cfg.retries + 1))))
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
        let body = chat_body(&self.cfg.model, image, mime, question, &self.cfg.sampling);
        let mut attempts = 0;
        let mut endpoint = String::new();
        let failed = |error: String, attempts: u32, endpoint: String| Outcome {
            verdict: Verdict::Failed,
            reply: String::new(),
            reasoning: None,
            finish_reason: None,
            attempts,
            latency_ms: started.elapsed().as_millis() as u64,
            followup: false,
            error: Some(error),
            endpoint,
        };
        let v = match self.send(&body, &mut attempts, &mut endpoint).await? {
            Ok(v) => v,
            Err((status, msg)) => {
                let what = if status == 0 { msg } else { format!("HTTP {status}: {msg}") };
                return Ok(failed(what, attempts, endpoint));
            }
        };
        let (content, reasoning, finish) = message(&v);
        let mut reply = content.clone().unwrap_or_default();
        let mut parsed = parse_verdict(content.as_deref(), reasoning.as_deref());
        let mut finish_reason = finish.clone();
        let mut followup = false;
        if parsed == Parsed::Unparsed || finish.as_deref() == Some("length") {
            followup = true;
            let prior = if reply.is_empty() {
                reasoning.clone().unwrap_or_default()
            } else {
                reply.clone()
            };
            let mut constraint = self.constraint.lock().map(|c| *c).unwrap_or(Constraint::Choice);
            for _ in 0..2 {
                let fb = followup_body(&body, &prior, &self.cfg.sampling, constraint);
                match self.send(&fb, &mut attempts, &mut endpoint).await? {
                    Ok(v2) => {
                        let (c2, r2, f2) = message(&v2);
                        let p2 = parse_verdict(c2.as_deref(), r2.as_deref());
                        reply.push_str("\n[follow-up] ");
                        reply.push_str(c2.as_deref().unwrap_or(""));
                        finish_reason = f2;
                        // A truncated first reply whose text had a verdict keeps it only if
                        // the follow-up has none.
                        if p2 != Parsed::Unparsed {
                            parsed = p2;
                        } else if finish.as_deref() == Some("length") {
                            parsed = Parsed::Unparsed;
                        }
                        break;
                    }
                    // The server does not know vLLM's `structured_outputs`: try the portable
                    // JSON schema, and keep using it.
                    Err((400, _)) if constraint == Constraint::Choice => {
                        constraint = Constraint::JsonSchema;
                        if let Ok(mut c) = self.constraint.lock() {
                            *c = Constraint::JsonSchema;
                        }
                    }
                    Err((status, msg)) => {
                        let what = if status == 0 { msg } else { format!("HTTP {status}: {msg}") };
                        return Ok(Outcome {
                            reply,
                            ..failed(format!("follow-up: {what}"), attempts, endpoint)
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
            verdict,
            reply,
            reasoning,
            finish_reason,
            attempts,
            latency_ms: started.elapsed().as_millis() as u64,
            followup,
            error: None,
            endpoint,
        })
    }
}

fn transport(err: &reqwest::Error) -> String {
    let kind = if err.is_timeout() {
        "timed out"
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

/// `(content, reasoning, finish_reason)` of the first choice, tolerating every server's
/// field names (`reasoning` on newer vLLM and Ollama, `reasoning_content` on SGLang,
/// llama.cpp and older vLLM).
fn message(v: &Value) -> (Option<String>, Option<String>, Option<String>) {
    let m = v.pointer("/choices/0/message");
    let text = |k: &str| m.and_then(|m| m.get(k)).and_then(Value::as_str).map(str::to_string);
    let content = text("content")
        .or_else(|| v.pointer("/choices/0/text").and_then(Value::as_str).map(str::to_string));
    let reasoning =
        text("reasoning").or_else(|| text("reasoning_content")).or_else(|| text("thinking"));
    let finish = v.pointer("/choices/0/finish_reason").and_then(Value::as_str).map(str::to_string);
    (content, reasoning, finish)
}
