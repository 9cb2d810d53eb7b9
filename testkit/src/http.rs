//! A minimal HTTP/1.1 server (keep-alive, Content-Length bodies) with the OpenAI-compatible
//! endpoints the client uses, each profile's routes, errors and replies, and the fault rules
//! applied per request.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use base64::Engine;
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

use crate::{Fault, Profile, State, Style, judge};

pub(crate) async fn serve(listener: TcpListener, state: Arc<State>) {
    while let Ok((stream, _)) = listener.accept().await {
        tokio::spawn(connection(stream, state.clone()));
    }
}

async fn connection(mut stream: TcpStream, state: Arc<State>) {
    let mut buf: Vec<u8> = Vec::new();
    loop {
        // Read one request: headers, then Content-Length bytes.
        let head_end = loop {
            if let Some(i) = find(&buf, b"\r\n\r\n") {
                break i;
            }
            let mut chunk = [0u8; 65536];
            match stream.read(&mut chunk).await {
                Ok(0) | Err(_) => return,
                Ok(n) => buf.extend_from_slice(&chunk[..n]),
            }
        };
        let head = String::from_utf8_lossy(&buf[..head_end]).to_string();
        let len: usize = head
            .lines()
            .find_map(|l| {
                l.to_ascii_lowercase()
                    .strip_prefix("content-length:")
                    .map(|v| v.trim().parse().unwrap_or(0))
            })
            .unwrap_or(0);
        while buf.len() < head_end + 4 + len {
            let mut chunk = [0u8; 65536];
            match stream.read(&mut chunk).await {
                Ok(0) | Err(_) => return,
                Ok(n) => buf.extend_from_slice(&chunk[..n]),
            }
        }
        let body = buf[head_end + 4..head_end + 4 + len].to_vec();
        buf.drain(..head_end + 4 + len);
        let first = head.lines().next().unwrap_or_default().to_string();
        let mut it = first.split_whitespace();
        let (method, path) = (it.next().unwrap_or(""), it.next().unwrap_or(""));
        let reply = route(&state, method, path, &body).await;
        let Some(Reply { status, body: text, retry_after, content_type }) = reply else {
            // Dropped connection.
            let _ = stream.shutdown().await;
            return;
        };
        let reason = match status {
            200 => "OK",
            400 => "Bad Request",
            404 => "Not Found",
            429 => "Too Many Requests",
            500 => "Internal Server Error",
            503 => "Service Unavailable",
            _ => "Status",
        };
        let extra = retry_after.map(|s| format!("Retry-After: {s}\r\n")).unwrap_or_default();
        let resp = format!(
            "HTTP/1.1 {status} {reason}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n{extra}Connection: keep-alive\r\n\r\n{text}",
            text.len()
        );
        if stream.write_all(resp.as_bytes()).await.is_err() {
            return;
        }
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// A response: status, body, optional `Retry-After`.
pub(crate) struct Reply {
    status: u16,
    body: String,
    retry_after: Option<u64>,
    content_type: &'static str,
}

impl Reply {
    fn json(status: u16, body: String) -> Reply {
        Reply { status, body, retry_after: None, content_type: "application/json" }
    }
}

/// An error in the profile's own shape.
fn error(p: Profile, status: u16, msg: &str) -> Option<Reply> {
    let body = match p {
        Profile::Generic => {
            json!({"error": {"message": msg, "type": "TestServerError", "code": status}})
        }
        Profile::Vllm => {
            json!({"error": {"message": msg, "type": "BadRequestError", "param": null, "code": status}})
        }
        Profile::Sglang => {
            json!({"object": "error", "message": msg, "type": "BadRequest", "param": null, "code": status})
        }
        Profile::Llamacpp => {
            json!({"error": {"code": status, "message": msg, "type": "server_error"}})
        }
        Profile::Ollama => {
            json!({"error": {"message": msg, "type": "api_error", "param": null, "code": null}})
        }
    };
    Some(Reply::json(status, body.to_string()))
}

/// A route the server does not have.
fn no_route(p: Profile, method: &str, path: &str) -> Option<Reply> {
    Some(match p {
        Profile::Vllm | Profile::Sglang => {
            Reply::json(404, json!({"detail": "Not Found"}).to_string())
        }
        Profile::Llamacpp => Reply::json(
            404,
            json!({"error": {"message": "File Not Found", "type": "not_found_error", "code": 404}})
                .to_string(),
        ),
        Profile::Ollama => {
            Reply { content_type: "text/plain", ..Reply::json(404, "404 page not found".into()) }
        }
        Profile::Generic => return error(p, 404, &format!("no route {method} {path}")),
    })
}

async fn route(state: &State, method: &str, path: &str, body: &[u8]) -> Option<Reply> {
    let p = state.options.profile;
    if p == Profile::Llamacpp && Instant::now() < state.ready_at {
        return Some(Reply::json(
            503,
            json!({"error": {"message": "Loading model", "type": "unavailable_error", "code": 503}}).to_string(),
        ));
    }
    // Which paths each server answers: llama-server also without /v1.
    let v1 = |p2: &str| path == format!("/v1{p2}") || (p == Profile::Llamacpp && path == p2);
    let models = if p == Profile::Generic { path.ends_with("/models") } else { v1("/models") };
    let chat = if p == Profile::Generic {
        path.ends_with("/chat/completions")
    } else {
        v1("/chat/completions")
    };
    match method {
        "GET" if models => Some(Reply::json(200, listing(state).to_string())),
        "GET" if p == Profile::Ollama && path == "/api/version" => {
            Some(Reply::json(200, json!({"version": "0.12.0"}).to_string()))
        }
        "GET" if p == Profile::Ollama && path == "/" => Some(Reply {
            content_type: "text/plain",
            ..Reply::json(200, "Ollama is running".into())
        }),
        "GET" if path.ends_with("/health") => Some(Reply::json(200, String::new())),
        "POST" if chat => chat_ollama_gate(state, body).await,
        _ => no_route(p, method, path),
    }
}

/// `GET /models` as each server lists it.
fn listing(state: &State) -> Value {
    let o = &state.options;
    let mut names = vec![state.model.clone()];
    names.extend(o.aliases.iter().cloned());
    match o.profile {
        Profile::Generic => {
            json!({"object": "list", "data": [{"id": state.model, "object": "model", "owned_by": "curate-testkit"}]})
        }
        Profile::Vllm => json!({"object": "list", "data": names.iter().map(|n| json!({
            "id": n, "object": "model", "created": 0, "owned_by": "vllm", "root": state.model,
            "parent": null, "max_model_len": state.max_model_len.load(Ordering::SeqCst), "permission": []})).collect::<Vec<_>>()}),
        Profile::Sglang => json!({"object": "list", "data": [{"id": state.model, "object": "model",
            "created": 0, "owned_by": "sglang", "root": state.model, "max_model_len": state.max_model_len.load(Ordering::SeqCst)}]}),
        Profile::Llamacpp => {
            let id = o.aliases.first().cloned().unwrap_or_else(|| state.model.clone());
            let mods = if o.no_vision { json!(["text"]) } else { json!(["text", "image"]) };
            json!({
                "models": [{"name": id, "model": id, "type": "model", "capabilities": ["completion"]}],
                "object": "list",
                "data": [{"id": id, "aliases": o.aliases, "tags": [], "object": "model", "created": 0,
                    "architecture": {"input_modalities": mods}, "owned_by": "llamacpp",
                    "meta": {"n_ctx": 8192}}],
            })
        }
        Profile::Ollama => {
            json!({"object": "list", "data": [{"id": state.model, "object": "model", "created": 0, "owned_by": "library"}]})
        }
    }
}

/// Ollama schedules a model that is not loaded yet through a bounded queue (503 beyond it,
/// no `Retry-After`) and runs Qwen3-VL one request at a time.
async fn chat_ollama_gate(state: &State, body: &[u8]) -> Option<Reply> {
    if state.options.profile != Profile::Ollama {
        return chat(state, body).await;
    }
    if !state.loaded.load(Ordering::SeqCst) {
        if state.pending.fetch_add(1, Ordering::SeqCst) >= state.options.max_queue {
            state.pending.fetch_sub(1, Ordering::SeqCst);
            state.chat_requests.fetch_add(1, Ordering::SeqCst);
            return error(
                Profile::Ollama,
                503,
                "server busy, please try again.  maximum pending requests exceeded",
            );
        }
        {
            let _g = state.load.lock().await;
            if !state.loaded.load(Ordering::SeqCst) {
                tokio::time::sleep(Duration::from_millis(state.options.loading_ms)).await;
                state.loaded.store(true, Ordering::SeqCst);
            }
        }
        state.pending.fetch_sub(1, Ordering::SeqCst);
    }
    let _one_at_a_time = state.runner.lock().await;
    chat(state, body).await
}

/// What the server took of a request: its prompt tokens, and the completion tokens left
/// when vLLM cut `max_tokens` to what its context leaves.
struct Req {
    prompt: u64,
    cap: Option<u64>,
}

fn completion(state: &State, req: &Req, mut message: Value, finish: &str) -> String {
    let prompt = req.prompt;
    let mut finish = finish.to_string();
    if let Some(cap) = req.cap {
        // The reply stops after `cap` tokens (one a byte at the worst).
        let mut left = cap as usize;
        for k in ["reasoning", "reasoning_content", "content"] {
            if let Some(t) = message.get(k).and_then(Value::as_str).map(str::to_string) {
                if t.len() > left {
                    let mut cut = left;
                    while !t.is_char_boundary(cut) {
                        cut -= 1;
                    }
                    message[k] = json!(t[..cut]);
                    finish = "length".into();
                }
                left = left.saturating_sub(t.len());
            }
        }
    }
    let finish = finish.as_str();
    let words = |k: &str| {
        message.get(k).and_then(Value::as_str).map_or(0, |s| s.split_whitespace().count())
    };
    let completion_tokens =
        (words("content") + words("reasoning") + words("reasoning_content")) as u64;
    let mut resp = json!({
        "id": "chatcmpl-test", "object": "chat.completion", "created": 0, "model": state.model,
        "choices": [{"index": 0, "message": message, "finish_reason": finish}],
        "usage": {"prompt_tokens": prompt, "completion_tokens": completion_tokens, "total_tokens": prompt + completion_tokens},
    });
    if state.options.profile == Profile::Ollama {
        resp["system_fingerprint"] = json!("fp_ollama");
    }
    resp.to_string()
}

/// The assistant message with the reasoning where this server puts it.
fn with_reasoning(state: &State, reasoning: &str, content: Option<&str>) -> Value {
    let inline = state.options.inline_think || matches!(state.options.profile, Profile::Generic);
    if inline {
        // The template opened <think>; an unfinished trace has no closing tag.
        let text = match content {
            Some(c) => format!("{reasoning}\n</think>\n\n{c}"),
            None => reasoning.to_string(),
        };
        return json!({"role": "assistant", "content": text});
    }
    let field = match state.options.profile {
        Profile::Vllm | Profile::Ollama => "reasoning",
        _ => "reasoning_content",
    };
    json!({"role": "assistant", "content": content, field: reasoning})
}

/// Prompt tokens of a request, counted the way a vLLM serving Qwen3-VL counts them, at the
/// worst a byte-level tokenizer can do: every byte of text one token, 5 per message for
/// ChatML's `<|im_start|>role\n … <|im_end|>\n`, 3 for the generation prompt, and per
/// image one token per 32×32 pixels (patch 16, merged 2×2) plus its two delimiters.
fn prompt_tokens(v: &Value) -> u64 {
    let mut n = 3u64;
    for m in v.get("messages").and_then(Value::as_array).into_iter().flatten() {
        n += 5;
        match m.get("content") {
            Some(Value::String(t)) => n += t.len() as u64,
            Some(Value::Array(parts)) => {
                for p in parts {
                    if let Some(t) = p.get("text").and_then(Value::as_str) {
                        n += t.len() as u64;
                    }
                    let url = p.pointer("/image_url/url").and_then(Value::as_str).unwrap_or("");
                    if let Some((_, b64)) = url.split_once(";base64,") {
                        let dims = base64::engine::general_purpose::STANDARD
                            .decode(b64)
                            .ok()
                            .and_then(|b| image::load_from_memory(&b).ok())
                            .map(|i| (u64::from(i.width()), u64::from(i.height())));
                        let (w, h) = dims.unwrap_or((32, 32));
                        n += w.div_ceil(32) * h.div_ceil(32) + 2;
                    }
                }
            }
            _ => {}
        }
    }
    n
}

/// The question text and image of the first user message.
fn parts(v: &Value) -> (String, Option<Vec<u8>>, bool) {
    let mut question = String::new();
    let mut image = None;
    let mut has_image = false;
    if let Some(content) = v.pointer("/messages/0/content").and_then(Value::as_array) {
        for p in content {
            match p.get("type").and_then(Value::as_str) {
                Some("text") => {
                    question = p.get("text").and_then(Value::as_str).unwrap_or_default().to_string()
                }
                Some("image_url") => {
                    has_image = true;
                    let url =
                        p.pointer("/image_url/url").and_then(Value::as_str).unwrap_or_default();
                    if let Some((_, b64)) = url.split_once(";base64,") {
                        image = base64::engine::general_purpose::STANDARD.decode(b64).ok();
                    }
                }
                _ => {}
            }
        }
    }
    (question, image, has_image)
}

fn label_of(question: &str) -> Option<String> {
    let start =
        question.find("whether \"").map(|i| i + 9).or_else(|| question.find('"').map(|i| i + 1))?;
    let end = question[start..].find('"')? + start;
    Some(question[start..end].to_string())
}

/// Whether the request names the served model the way this server resolves names.
fn model_ok(state: &State, model: &str) -> bool {
    let o = &state.options;
    match o.profile {
        Profile::Generic => model == state.model,
        Profile::Vllm => model == state.model || o.aliases.iter().any(|a| a == model),
        // Neither checks the name of a single served model.
        Profile::Sglang | Profile::Llamacpp => true,
        Profile::Ollama => {
            let tagged =
                if model.contains(':') { model.to_string() } else { format!("{model}:latest") };
            tagged == state.model || model == state.model
        }
    }
}

/// The follow-up constraint this server honours, if the request carries it: `Some(true)` for
/// a JSON schema (answer `{"verdict": …}`), `Some(false)` for a choice or regex (answer the
/// word). Everything else is dropped, as the real server drops it.
fn honoured_constraint(p: Profile, v: &Value) -> Option<bool> {
    let rf_schema = v.pointer("/response_format/type").and_then(Value::as_str)
        == Some("json_schema")
        && v.pointer("/response_format/json_schema/schema").is_some_and(Value::is_object);
    match p {
        Profile::Vllm => {
            if v.pointer("/structured_outputs/choice").is_some_and(Value::is_array) {
                Some(false)
            } else {
                rf_schema.then_some(true)
            }
        }
        Profile::Sglang => {
            if v.get("regex").is_some_and(Value::is_string) {
                Some(false)
            } else {
                rf_schema.then_some(true)
            }
        }
        Profile::Llamacpp => {
            (rf_schema || v.get("json_schema").is_some_and(Value::is_object)).then_some(true)
        }
        Profile::Ollama | Profile::Generic => rf_schema.then_some(true),
    }
}

/// Whether the first request carries the answer schema (`reasoning` string with a
/// `maxLength`, `answer` enum exactly Correct/Incorrect) where this server reads it: vLLM
/// `structured_outputs.json` or `response_format`, llama-server top-level `json_schema` or
/// `response_format`, SGLang `response_format` with a `name`, Ollama and a generic server
/// `response_format`. A schema elsewhere is dropped, as the real server drops it.
fn honoured_schema(p: Profile, v: &Value) -> bool {
    let rf = (v.pointer("/response_format/type").and_then(Value::as_str) == Some("json_schema"))
        .then(|| v.pointer("/response_format/json_schema/schema"))
        .flatten();
    let named = v.pointer("/response_format/json_schema/name").is_some_and(Value::is_string);
    let schema = match p {
        Profile::Vllm => v.pointer("/structured_outputs/json").or(rf),
        Profile::Llamacpp => v.get("json_schema").or(rf),
        Profile::Sglang => rf.filter(|_| named),
        Profile::Ollama | Profile::Generic => rf,
    };
    schema.is_some_and(|s| {
        s.pointer("/properties/answer/enum") == Some(&json!(["Correct", "Incorrect"]))
            && s.pointer("/properties/reasoning/type") == Some(&json!("string"))
            && s.pointer("/properties/reasoning/maxLength").is_some_and(Value::is_u64)
    })
}

/// The options a class question's reply is constrained to, where this server reads the
/// constraint: vLLM `structured_outputs.choice`, SGLang `regex` (a plain alternation),
/// else a `response_format` schema with a `class` enum. `Some((options, json))`.
fn class_constraint(p: Profile, v: &Value) -> Option<(Vec<String>, bool)> {
    let strings = |a: &Value| -> Option<Vec<String>> {
        a.as_array().map(|a| a.iter().filter_map(Value::as_str).map(str::to_string).collect())
    };
    let rf_enum = (v.pointer("/response_format/type").and_then(Value::as_str)
        == Some("json_schema"))
    .then(|| v.pointer("/response_format/json_schema/schema/properties/class/enum"))
    .flatten()
    .and_then(strings)
    .map(|o| (o, true));
    match p {
        Profile::Vllm => v
            .pointer("/structured_outputs/choice")
            .and_then(strings)
            .map(|o| (o, false))
            .or(rf_enum),
        Profile::Sglang => {
            let re = v.get("regex").and_then(Value::as_str)?;
            let inner = re.strip_prefix('(')?.strip_suffix(')')?;
            let opts = inner.split('|').map(|o| o.replace('\\', "")).collect();
            Some((opts, false))
        }
        Profile::Llamacpp | Profile::Ollama | Profile::Generic => rf_enum,
    }
}

/// The options a class question lists (the quoted names after "Which of these").
fn listed_options(question: &str) -> Option<Vec<String>> {
    let rest = &question[question.find("Which of these")?..];
    let line = rest.lines().next()?;
    Some(line.split('"').skip(1).step_by(2).map(str::to_string).collect())
}

/// The error model: whether the judge errs on this question (a seeded hash of the image
/// and the question against `error_rate`).
fn errs(state: &State, image: &[u8], question: &str, salt: &str) -> bool {
    crate::errs(state.options.error_rate, state.options.error_seed, image, question, salt)
}

/// Whether the request turns thinking off the way this server takes it.
fn thinking_off(p: Profile, v: &Value) -> bool {
    let effort_none = v.get("reasoning_effort").and_then(Value::as_str) == Some("none")
        || v.pointer("/reasoning/effort").and_then(Value::as_str) == Some("none");
    let kwarg = v.pointer("/chat_template_kwargs/enable_thinking") == Some(&json!(false));
    match p {
        Profile::Vllm | Profile::Sglang | Profile::Llamacpp => kwarg || effort_none,
        Profile::Ollama => effort_none,
        Profile::Generic => false,
    }
}

/// Words a thinking model spends reasoning before a follow-up answer when thinking is on.
const FOLLOWUP_THINKING_WORDS: usize = 40;

async fn chat(state: &State, body: &[u8]) -> Option<Reply> {
    let n = state.chat_requests.fetch_add(1, Ordering::SeqCst);
    let p = state.options.profile;
    let Ok(v) = serde_json::from_slice::<Value>(body) else {
        return error(p, 400, "request body is not JSON");
    };
    let (question, image, has_image) = parts(&v);
    let prompt = prompt_tokens(&v);
    let mut req = Req { prompt, cap: None };
    // vLLM (0.32) against its context: max_tokens above it, or a prompt longer than it, is
    // refused; a prompt that leaves less than max_tokens gets its completion cut to what
    // is left.
    if p == Profile::Vllm {
        let max_tokens = v.get("max_tokens").and_then(Value::as_u64).unwrap_or(0);
        let limit = state.max_model_len.load(Ordering::SeqCst);
        let refused = if max_tokens > limit {
            Some(format!(
                "max_tokens={max_tokens} cannot be greater than max_model_len={limit}. Please request fewer output tokens."
            ))
        } else if prompt >= limit {
            Some(format!(
                "This model's maximum context length is {limit} tokens. However, your prompt contains {prompt} input tokens, which exceeds this limit even without any output tokens. Please reduce the length of the input prompt."
            ))
        } else {
            None
        };
        if let Some(msg) = refused {
            state.context_refused.fetch_add(1, Ordering::SeqCst);
            return error(p, 400, &msg);
        }
        if prompt + max_tokens > limit {
            req.cap = Some(limit - prompt);
            state.context_cut.fetch_add(1, Ordering::SeqCst);
        }
    }
    let rules: Vec<crate::Rule> = state.rules.lock().map(|r| r.clone()).unwrap_or_default();
    let active: Vec<Fault> =
        rules.iter().filter(|r| r.applies(n, &question)).map(|r| r.fault.clone()).collect();
    let mut delay = state.latency_ms.load(Ordering::SeqCst);
    for f in &active {
        if let Fault::Latency(ms) = f {
            delay += ms;
        }
    }
    if delay > 0 {
        tokio::time::sleep(Duration::from_millis(delay)).await;
    }
    let model = v.get("model").and_then(Value::as_str).unwrap_or("");
    if !model_ok(state, model) {
        let msg = match p {
            Profile::Ollama => format!("model '{model}' not found"),
            Profile::Vllm => {
                format!("The model `{model}` does not exist. Valid aliases: {}.", state.model)
            }
            _ => format!("The model `{model}` does not exist."),
        };
        return error(p, 404, &msg);
    }
    if has_image && state.options.no_vision {
        return error(
            p,
            500,
            "image input is not supported - hint: if this is unexpected, you may need to provide the mmproj",
        );
    }
    let followup = v.get("messages").and_then(Value::as_array).is_some_and(|m| m.len() >= 3);
    for f in &active {
        match f {
            Fault::Hang => {
                tokio::time::sleep(Duration::from_secs(3600)).await;
                return None;
            }
            Fault::Drop => return None,
            Fault::TooManyRequests(s) => {
                let body = json!({"error": {"message": "rate limited", "code": 429}}).to_string();
                return Some(Reply { retry_after: Some(*s), ..Reply::json(429, body) });
            }
            Fault::Status(code) => return error(p, *code, "injected failure"),
            Fault::MalformedJson => {
                return Some(Reply::json(200, "{\"choices\": [ this is not json".into()));
            }
            Fault::NoChoiceSupport if followup && v.get("structured_outputs").is_some() => {
                return error(p, 400, "unknown field structured_outputs");
            }
            _ => {}
        }
    }
    let plain = |text: &str| json!({"role": "assistant", "content": text});
    if let Some(text) = state.fixed_reply.lock().ok().and_then(|r| r.clone()) {
        return Some(Reply::json(200, completion(state, &req, plain(&text), "stop")));
    }
    if let Some(listed) = listed_options(&question) {
        return class_answer(state, &req, &v, &question, image.as_deref(), &listed);
    }
    let Some(label) = label_of(&question) else {
        return error(p, 400, "no quoted label in the question");
    };
    if let Ok(mut l) = state.labels_asked.lock() {
        l.push(label.clone());
    }
    let Some(bytes) = image else { return error(p, 400, "no image in the request") };
    let Ok(img) = image::load_from_memory(&bytes) else {
        return error(p, 400, "image does not decode");
    };
    let rgb = img.to_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let j = judge(rgb.as_raw(), w, h);
    // The verdict errs at its own rate for right and for wrong labels where one is set.
    let truth = j.class == Some(label.as_str());
    let o = &state.options;
    let rate = if truth { o.error_rate_right } else { o.error_rate_wrong }.unwrap_or(o.error_rate);
    let ok = truth != crate::errs(rate, o.error_seed, &bytes, &question, "verdict");
    let word = if ok { "Correct" } else { "Incorrect" };
    let other = if ok { "Incorrect" } else { "Correct" };
    let thinking = state.options.style == Style::Thinking;
    if followup {
        state.followups.fetch_add(1, Ordering::SeqCst);
        let constraint = honoured_constraint(p, &v);
        if constraint.is_some() {
            state.followups_constrained.fetch_add(1, Ordering::SeqCst);
        }
        let off = thinking_off(p, &v);
        if off {
            state.followups_thinking_off.fetch_add(1, Ordering::SeqCst);
        }
        let answer = match constraint {
            Some(true) => json!({"verdict": word}).to_string(),
            Some(false) => word.to_string(),
            // Unconstrained, the model rambles without a verdict.
            None => "It is hard to say from this crop alone.".to_string(),
        };
        let still_thinking = !off || state.options.ignores_thinking_off;
        if thinking && still_thinking {
            // The constraint only starts after the reasoning.
            let trace = format!("The user wants one word, \"{word}\" or \"{other}\". ")
                .repeat(FOLLOWUP_THINKING_WORDS / 8);
            let budget = v.get("max_tokens").and_then(Value::as_u64).unwrap_or(16) as usize;
            if budget < FOLLOWUP_THINKING_WORDS + 4 {
                let cut: String =
                    trace.split_whitespace().take(budget).collect::<Vec<_>>().join(" ");
                return Some(Reply::json(
                    200,
                    completion(state, &req, with_reasoning(state, &cut, None), "length"),
                ));
            }
            return Some(Reply::json(
                200,
                completion(state, &req, with_reasoning(state, &trace, Some(&answer)), "stop"),
            ));
        }
        return Some(Reply::json(200, completion(state, &req, plain(&answer), "stop")));
    }
    let seen = j.class.unwrap_or("nothing I recognise");
    let steps = format!(
        "1. The outlined region mostly encloses a {seen} ({} contour pixels).\n2. \"{label}\" {} a reasonable semantic label for it.\n3.",
        j.contour_pixels,
        if ok { "is" } else { "is not" }
    );
    // A thinking trace quotes both words and leans the wrong way before it concludes: a
    // client that reads it gets the wrong verdict.
    let trace = format!(
        "The user asks me to answer \"Correct\" or \"Incorrect\". At first glance the outline looks like something else, so {other} seems right. Looking again, the region mostly encloses a {seen} ({} contour pixels), and the label is \"{label}\". Hmm, {other}? Let me check the contour once more before answering.",
        j.contour_pixels
    );
    for f in &active {
        match f {
            Fault::NullContent => {
                return Some(Reply::json(
                    200,
                    completion(state, &req, json!({"role": "assistant", "content": null}), "stop"),
                ));
            }
            Fault::Truncated if thinking => {
                let cut = trace[..trace.len() * 2 / 3].to_string();
                return Some(Reply::json(
                    200,
                    completion(state, &req, with_reasoning(state, &cut, None), "length"),
                ));
            }
            Fault::Truncated => {
                let cut = steps[..steps.len() / 2].to_string();
                return Some(Reply::json(200, completion(state, &req, plain(&cut), "length")));
            }
            Fault::NoVerdict if thinking => {
                return Some(Reply::json(
                    200,
                    completion(
                        state,
                        &req,
                        with_reasoning(state, &trace, Some("Let me think about the label.")),
                        "stop",
                    ),
                ));
            }
            Fault::NoVerdict => {
                return Some(Reply::json(200, completion(state, &req, plain(&steps), "stop")));
            }
            Fault::Html => {
                let text = "<script>document.title='pwned'</script><img src=x onerror=\"document.body.dataset.pwned='1'\"> <b>bold</b> Incorrect";
                return Some(Reply::json(200, completion(state, &req, plain(text), "stop")));
            }
            Fault::Ramble(n) => {
                let line = "The outlined region is hard to make out at this size. ";
                let text: String = line.repeat(*n as usize / line.len() + 1)[..*n as usize].into();
                return Some(Reply::json(200, completion(state, &req, plain(&text), "stop")));
            }
            Fault::Huge(n) => {
                let pad = "x".repeat(*n as usize);
                return Some(Reply::json(
                    200,
                    completion(state, &req, plain(&format!("{pad} {word}")), "stop"),
                ));
            }
            _ => {}
        }
    }
    if honoured_schema(p, &v) {
        state.schema_answers.fetch_add(1, Ordering::SeqCst);
        let reasoning = steps.trim_end_matches("\n3.").replace('\n', " ");
        let answer = json!({"reasoning": reasoning, "answer": word}).to_string();
        if thinking {
            return Some(Reply::json(
                200,
                completion(state, &req, with_reasoning(state, &trace, Some(&answer)), "stop"),
            ));
        }
        return Some(Reply::json(200, completion(state, &req, plain(&answer), "stop")));
    }
    if thinking {
        let answer = format!("**Answer: {word}**");
        return Some(Reply::json(
            200,
            completion(state, &req, with_reasoning(state, &trace, Some(&answer)), "stop"),
        ));
    }
    Some(Reply::json(200, completion(state, &req, plain(&format!("{steps} {word}")), "stop")))
}

/// The class question: the judge's class if listed, else "none of these" (the last
/// option), or, where the error model errs, another option; constrained replies are the
/// bare option (choice, regex) or `{"class": …}` (schema), an unconstrained one is a
/// sentence.
fn class_answer(
    state: &State,
    req: &Req,
    v: &Value,
    question: &str,
    image: Option<&[u8]>,
    listed: &[String],
) -> Option<Reply> {
    let p = state.options.profile;
    state.class_questions.fetch_add(1, Ordering::SeqCst);
    let Some(bytes) = image else { return error(p, 400, "no image in the request") };
    let Ok(img) = image::load_from_memory(bytes) else {
        return error(p, 400, "image does not decode");
    };
    let rgb = img.to_rgb8();
    let j = judge(rgb.as_raw(), rgb.width() as usize, rgb.height() as usize);
    let none = listed.last().cloned().unwrap_or_default();
    let right =
        j.class.and_then(|c| listed.iter().find(|o| o.as_str() == c).cloned()).unwrap_or(none);
    let chosen = if errs(state, bytes, question, "class") && listed.len() > 1 {
        let k = listed.iter().position(|o| *o == right).unwrap_or(0);
        listed[(k + 1) % listed.len()].clone()
    } else {
        right
    };
    let plain = |text: &str| json!({"role": "assistant", "content": text});
    let text = match class_constraint(p, v) {
        Some((options, json)) if options == listed => {
            state.class_constrained.fetch_add(1, Ordering::SeqCst);
            if json { json!({"class": chosen}).to_string() } else { chosen }
        }
        _ => format!("The outlined object looks like a {chosen}, I think."),
    };
    Some(Reply::json(200, completion(state, req, plain(&text), "stop")))
}
