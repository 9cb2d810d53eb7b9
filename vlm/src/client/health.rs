//! Readiness: probing the endpoints, the listed models and their context, waiting for a
//! server that is still starting.

use super::*;

impl Client {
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

    pub(super) async fn get(&self, url: &str) -> Result<(u16, String), reqwest::Error> {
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
    pub(super) async fn is_ollama(&self, url: &str) -> bool {
        let probe = format!("{}/api/version", ServerKind::native_root(url));
        match self.get(&probe).await {
            Ok((200, body)) => serde_json::from_str::<Value>(&body)
                .ok()
                .is_some_and(|v| v.get("version").is_some()),
            _ => false,
        }
    }

    pub(super) async fn check_endpoint(&self, e: &Endpoint) -> Result<Check, VlmError> {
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
    pub(super) async fn probe_ready(&self) -> Probe {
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
    pub(super) fn needed_context(&self) -> u64 {
        u64::from(self.cfg.sampling.max_tokens) + u64::from(self.cfg.min_prompt_tokens)
    }

    /// The smallest context an endpoint lists (`None`: none lists one).
    pub(super) fn listed_context(&self) -> Option<u64> {
        self.endpoints.iter().map(|e| e.context.load(Ordering::SeqCst)).filter(|&n| n > 0).min()
    }
}
