//! A minimal HTTP/1.1 server (keep-alive, Content-Length bodies) with the OpenAI-compatible
//! endpoints the client uses, and the fault rules applied per request.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use base64::Engine;
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

use crate::{Fault, State, judge};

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
        let reply = match (method, path) {
            ("GET", p) if p.ends_with("/models") => {
                Some(Reply::json(200, json!({"object": "list", "data": [{"id": state.model, "object": "model", "owned_by": "curate-testkit"}]}).to_string()))
            }
            ("GET", p) if p.ends_with("/health") => Some(Reply::json(200, String::new())),
            ("POST", p) if p.ends_with("/chat/completions") => chat(&state, &body).await,
            _ => error(404, &format!("no route {method} {path}")),
        };
        let Some(Reply { status, body: text, retry_after }) = reply else {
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
            "HTTP/1.1 {status} {reason}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n{extra}Connection: keep-alive\r\n\r\n{text}",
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

/// A response: status, JSON body, optional `Retry-After`.
pub(crate) struct Reply {
    status: u16,
    body: String,
    retry_after: Option<u64>,
}

impl Reply {
    fn json(status: u16, body: String) -> Reply {
        Reply { status, body, retry_after: None }
    }
}

fn error(status: u16, msg: &str) -> Option<Reply> {
    Some(Reply::json(
        status,
        json!({"error": {"message": msg, "type": "TestServerError", "code": status}}).to_string(),
    ))
}

fn completion(model: &str, content: Value, finish: &str) -> String {
    json!({
        "id": "chatcmpl-test", "object": "chat.completion", "created": 0, "model": model,
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": finish}],
        "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
    })
    .to_string()
}

/// The question text and image of the first user message.
fn parts(v: &Value) -> (String, Option<Vec<u8>>) {
    let mut question = String::new();
    let mut image = None;
    if let Some(content) = v.pointer("/messages/0/content").and_then(Value::as_array) {
        for p in content {
            match p.get("type").and_then(Value::as_str) {
                Some("text") => {
                    question = p.get("text").and_then(Value::as_str).unwrap_or_default().to_string()
                }
                Some("image_url") => {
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
    (question, image)
}

fn label_of(question: &str) -> Option<String> {
    let start =
        question.find("whether \"").map(|i| i + 9).or_else(|| question.find('"').map(|i| i + 1))?;
    let end = question[start..].find('"')? + start;
    Some(question[start..end].to_string())
}

async fn chat(state: &State, body: &[u8]) -> Option<Reply> {
    let n = state.chat_requests.fetch_add(1, Ordering::SeqCst);
    let Ok(v) = serde_json::from_slice::<Value>(body) else {
        return error(400, "request body is not JSON");
    };
    let (question, image) = parts(&v);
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
    if v.get("model").and_then(Value::as_str) != Some(state.model.as_str()) {
        return error(
            404,
            &format!(
                "The model `{}` does not exist.",
                v.get("model").and_then(Value::as_str).unwrap_or("")
            ),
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
                return Some(Reply { status: 429, body, retry_after: Some(*s) });
            }
            Fault::Status(code) => return error(*code, "injected failure"),
            Fault::MalformedJson => {
                return Some(Reply::json(200, "{\"choices\": [ this is not json".into()));
            }
            Fault::NoChoiceSupport if followup && v.get("structured_outputs").is_some() => {
                return error(400, "unknown field structured_outputs");
            }
            _ => {}
        }
    }
    if let Some(text) = state.fixed_reply.lock().ok().and_then(|r| r.clone()) {
        return Some(Reply::json(200, completion(&state.model, json!(text), "stop")));
    }
    let Some(label) = label_of(&question) else {
        return error(400, "no quoted label in the question");
    };
    if let Ok(mut l) = state.labels_asked.lock() {
        l.push(label.clone());
    }
    let Some(bytes) = image else { return error(400, "no image in the request") };
    let Ok(img) = image::load_from_memory(&bytes) else {
        return error(400, "image does not decode");
    };
    let rgb = img.to_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let j = judge(rgb.as_raw(), w, h);
    let ok = j.class == Some(label.as_str());
    let word = if ok { "Correct" } else { "Incorrect" };
    if followup {
        let content = if v.get("response_format").is_some() {
            json!({"verdict": word}).to_string()
        } else {
            word.to_string()
        };
        return Some(Reply::json(200, completion(&state.model, json!(content), "stop")));
    }
    let seen = j.class.unwrap_or("nothing I recognise");
    let reasoning = format!(
        "1. The outlined region mostly encloses a {seen} ({} contour pixels).\n2. \"{label}\" {} a reasonable semantic label for it.\n3.",
        j.contour_pixels,
        if ok { "is" } else { "is not" }
    );
    for f in &active {
        match f {
            Fault::NullContent => {
                return Some(Reply::json(200, completion(&state.model, Value::Null, "stop")));
            }
            Fault::Truncated => {
                let cut = reasoning[..reasoning.len() / 2].to_string();
                return Some(Reply::json(200, completion(&state.model, json!(cut), "length")));
            }
            Fault::NoVerdict => {
                return Some(Reply::json(
                    200,
                    completion(&state.model, json!(reasoning.clone()), "stop"),
                ));
            }
            Fault::Html => {
                let text = "<script>document.title='pwned'</script><img src=x onerror=\"document.body.dataset.pwned='1'\"> <b>bold</b> Incorrect";
                return Some(Reply::json(200, completion(&state.model, json!(text), "stop")));
            }
            _ => {}
        }
    }
    Some(Reply::json(200, completion(&state.model, json!(format!("{reasoning} {word}")), "stop")))
}
