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

mod chat;
mod class;
mod constraints;
mod reply;

use chat::*;
use class::*;
use constraints::*;
use reply::*;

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
