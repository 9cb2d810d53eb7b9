//! One request on the wire: sending with retries over the endpoints, reading a capped reply,
//! the circuit breaker, and what a failed request says.

use super::*;

pub(super) fn error_message(body: &str) -> String {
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

pub(super) fn is_loopback(url: &str) -> bool {
    let rest = url.split("://").nth(1).unwrap_or("");
    ["127.", "localhost", "[::1]"].iter().any(|p| rest.starts_with(p))
}

/// A refused connection: the port is closed (vLLM and SGLang while loading).
pub(super) fn refused(err: &reqwest::Error) -> bool {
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

pub(super) fn transport(err: &reqwest::Error) -> String {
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
pub(super) async fn read_capped(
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
pub(super) fn message(v: &Value) -> (Option<String>, Option<String>, Option<String>) {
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
pub(super) fn inline_reasoning(content: &str) -> Option<&str> {
    match content.rfind("</think>") {
        Some(i) => Some(content[..i].trim_start_matches("<think>")),
        None => content.find("<think>").map(|i| &content[i + "<think>".len()..]),
    }
}

impl Client {
    pub(super) async fn attempt(&self, e: &Endpoint, body: &Value) -> Attempt {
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

    pub(super) fn note_failure(&self, e: &Endpoint) {
        self.consecutive_failures.fetch_add(1, Ordering::SeqCst);
        let f = e.failures.fetch_add(1, Ordering::SeqCst) + 1;
        if self.endpoints.len() > 1 && f >= 3 {
            self.take_down(e);
            e.failures.store(0, Ordering::SeqCst);
        }
    }

    /// A busy endpoint among several is left out for a while like a failing one, so the
    /// others get its work; it does not count towards the breaker.
    pub(super) fn note_busy(&self, e: &Endpoint) {
        let f = e.failures.fetch_add(1, Ordering::SeqCst) + 1;
        if self.endpoints.len() > 1 && f >= 3 {
            self.take_down(e);
            e.failures.store(0, Ordering::SeqCst);
        }
    }

    pub(super) fn note_success(&self, e: &Endpoint) {
        self.consecutive_failures.store(0, Ordering::SeqCst);
        if let Ok(mut b) = self.busy_since.lock() {
            *b = None;
        }
        e.failures.store(0, Ordering::SeqCst);
        if let Ok(mut d) = e.down_until.lock() {
            *d = None;
        }
    }

    pub(super) fn all_urls(&self) -> String {
        self.endpoints.iter().map(|e| e.url.clone()).collect::<Vec<_>>().join(", ")
    }

    pub(super) fn break_with(&self, err: VlmError) -> VlmError {
        if let Ok(mut b) = self.broken.lock() {
            b.get_or_insert(err.clone());
        }
        err
    }

    /// A busy answer: how long the server has answered nothing but busy, and whether that
    /// is past the breaker's wait.
    pub(super) fn busy_for(&self) -> Duration {
        let Ok(mut b) = self.busy_since.lock() else { return Duration::ZERO };
        b.get_or_insert_with(Instant::now).elapsed()
    }

    /// While the breaker is open, one task probes the server until it recovers; the others
    /// wait. Gives up (fatally) after `breaker_wait`.
    pub(super) async fn wait_if_open(&self) -> Result<(), VlmError> {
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
    pub(super) async fn send(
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
}
