//! The client against a tiny loopback server scripted per test: retries, busy answers,
//! `Retry-After`, the circuit breaker and its probe, the reply cap, readiness, profiles.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

use super::*;

/// What the script answers: status, extra headers, body; `length: false` sends no
/// Content-Length and closes the connection after the body.
struct Answer {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
    length: bool,
}

fn answer(status: u16, body: Value) -> Answer {
    Answer { status, headers: vec![], body: body.to_string().into_bytes(), length: true }
}

fn completion(content: &str, finish: &str) -> Answer {
    answer(
        200,
        json!({"choices": [{"message": {"content": content}, "finish_reason": finish}],
        "usage": {"prompt_tokens": 10, "completion_tokens": 3, "total_tokens": 13}}),
    )
}

type Script = Arc<dyn Fn(&str, &str, &Value) -> Answer + Send + Sync>;

/// Requests seen: (method, path, body).
type Log = Arc<Mutex<Vec<(String, String, Value)>>>;

async fn serve_on(listener: TcpListener, script: Script, log: Log) {
    while let Ok((mut s, _)) = listener.accept().await {
        let (script, log) = (script.clone(), log.clone());
        tokio::spawn(async move {
            let mut buf = Vec::new();
            loop {
                let head_end = loop {
                    if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                        break i;
                    }
                    let mut chunk = [0u8; 65536];
                    match s.read(&mut chunk).await {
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
                            .map(|v| v.trim().parse().unwrap())
                    })
                    .unwrap_or(0);
                while buf.len() < head_end + 4 + len {
                    let mut chunk = [0u8; 65536];
                    match s.read(&mut chunk).await {
                        Ok(0) | Err(_) => return,
                        Ok(n) => buf.extend_from_slice(&chunk[..n]),
                    }
                }
                let body: Value = serde_json::from_slice(&buf[head_end + 4..head_end + 4 + len])
                    .unwrap_or(Value::Null);
                buf.drain(..head_end + 4 + len);
                let mut it = head.lines().next().unwrap().split_whitespace();
                let (method, path) =
                    (it.next().unwrap().to_string(), it.next().unwrap().to_string());
                log.lock().unwrap().push((method.clone(), path.clone(), body.clone()));
                let a = script(&method, &path, &body);
                let mut out =
                    format!("HTTP/1.1 {} X\r\nContent-Type: application/json\r\n", a.status);
                for (k, v) in &a.headers {
                    out.push_str(&format!("{k}: {v}\r\n"));
                }
                if a.length {
                    out.push_str(&format!("Content-Length: {}\r\n\r\n", a.body.len()));
                } else {
                    out.push_str("Connection: close\r\n\r\n");
                }
                let mut bytes = out.into_bytes();
                bytes.extend_from_slice(&a.body);
                if s.write_all(&bytes).await.is_err() || !a.length {
                    let _ = s.shutdown().await;
                    return;
                }
            }
        });
    }
}

async fn server(
    script: impl Fn(&str, &str, &Value) -> Answer + Send + Sync + 'static,
) -> (String, Log) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    let log: Log = Arc::default();
    tokio::spawn(serve_on(listener, Arc::new(script), log.clone()));
    (url, log)
}

fn config(url: &str) -> ClientConfig {
    ClientConfig {
        backoff_base: Duration::from_millis(5),
        backoff_max: Duration::from_millis(20),
        breaker_wait: Duration::from_millis(400),
        ready_timeout: Duration::from_secs(5),
        ..ClientConfig::new(vec![url.to_string()], "m")
    }
}

fn chats(log: &Log) -> usize {
    log.lock().unwrap().iter().filter(|r| r.1.ends_with("/chat/completions")).count()
}

async fn ask(c: &Client) -> Result<Outcome, VlmError> {
    c.verify(b"\x89PNG", "image/png", "Is it a \"chair\"?").await
}

/// A counter the script can read.
fn counter() -> Arc<std::sync::atomic::AtomicUsize> {
    Arc::default()
}

#[tokio::test]
async fn transient_failures_are_retried_up_to_the_retry_count() {
    let n = counter();
    let k = n.clone();
    let (url, log) = server(move |_, _, _| {
        if k.fetch_add(1, Ordering::SeqCst) < 2 {
            answer(500, json!({"error": {"message": "boom"}}))
        } else {
            completion("Correct", "stop")
        }
    })
    .await;
    let c = Client::new(config(&url)).unwrap();
    let o = ask(&c).await.unwrap();
    assert_eq!((o.verdict, o.attempts), (Verdict::Correct, 3));
    assert_eq!(o.usage, Usage { prompt_tokens: 10, completion_tokens: 3, total_tokens: 13 });
    // With one retry, two failures are a failed request, never a verdict.
    n.store(0, Ordering::SeqCst);
    let c = Client::new(ClientConfig { retries: 1, ..config(&url) }).unwrap();
    let o = ask(&c).await.unwrap();
    assert_eq!(o.verdict, Verdict::Failed);
    assert!(o.error.as_deref().unwrap().contains("boom"), "{o:?}");
    assert_eq!(chats(&log), 5);
}

#[tokio::test]
async fn busy_answers_do_not_use_up_retries_and_rejections_are_not_retried() {
    let n = counter();
    let k = n.clone();
    let (url, _) = server(move |_, _, b| {
        if b["messages"][0]["content"][1]["text"] == "bad" {
            return answer(400, json!({"object": "error", "message": "bad request", "code": 400}));
        }
        // Ollama's queue-full answer: 503, no Retry-After.
        if k.fetch_add(1, Ordering::SeqCst) < 6 {
            answer(503, json!({"error": {"message": "server busy, please try again.  maximum pending requests exceeded", "code": null}}))
        } else {
            completion("Incorrect", "stop")
        }
    })
    .await;
    let c = Client::new(ClientConfig { retries: 0, ..config(&url) }).unwrap();
    let o = ask(&c).await.unwrap();
    assert_eq!((o.verdict, o.attempts), (Verdict::Incorrect, 7));
    let o = c.verify(b"x", "image/png", "bad").await.unwrap();
    assert_eq!((o.verdict, o.attempts), (Verdict::Failed, 1));
    assert!(o.error.unwrap().contains("HTTP 400: bad request"));
}

#[tokio::test]
async fn retry_after_seconds_are_waited() {
    let n = counter();
    let k = n.clone();
    let (url, _) = server(move |_, _, _| {
        if k.fetch_add(1, Ordering::SeqCst) == 0 {
            Answer {
                headers: vec![("Retry-After".into(), "1".into())],
                ..answer(429, json!({"error": "slow down"}))
            }
        } else {
            completion("Correct", "stop")
        }
    })
    .await;
    let c = Client::new(config(&url)).unwrap();
    let t = Instant::now();
    assert_eq!(ask(&c).await.unwrap().verdict, Verdict::Correct);
    assert!(t.elapsed() >= Duration::from_millis(950), "{:?}", t.elapsed());
}

#[tokio::test]
async fn the_breaker_opens_after_consecutive_failures_and_stops_when_the_server_stays_down() {
    let (url, log) =
        server(|_, _, _| answer(500, json!({"error": {"message": "engine dead"}}))).await;
    let c =
        Client::new(ClientConfig { breaker_threshold: 3, retries: 10, ..config(&url) }).unwrap();
    match ask(&c).await {
        Err(VlmError::BreakerOpen { failures, .. }) => assert!(failures >= 3),
        other => panic!("{other:?}"),
    }
    // Once open for good, nothing more is sent.
    let before = chats(&log);
    assert!(matches!(ask(&c).await, Err(VlmError::BreakerOpen { .. })));
    assert_eq!(chats(&log), before);
}

#[tokio::test]
async fn the_breaker_closes_when_a_probe_with_an_image_succeeds() {
    let n = counter();
    let k = n.clone();
    let (url, log) = server(move |_, path, _| {
        if path.ends_with("/models") {
            return answer(200, json!({"data": [{"id": "m", "owned_by": "vllm"}]}));
        }
        if k.fetch_add(1, Ordering::SeqCst) < 3 {
            answer(502, json!({"detail": "bad gateway"}))
        } else {
            completion("Correct", "stop")
        }
    })
    .await;
    let c = Client::new(ClientConfig { breaker_threshold: 2, retries: 5, ..config(&url) }).unwrap();
    assert_eq!(ask(&c).await.unwrap().verdict, Verdict::Correct);
    let probes: Vec<Value> = log
        .lock()
        .unwrap()
        .iter()
        .filter(|r| r.2["max_tokens"] == 1)
        .map(|r| r.2.clone())
        .collect();
    assert!(!probes.is_empty(), "the breaker probed");
    for p in probes {
        assert!(
            p["messages"][0]["content"][0]["image_url"]["url"]
                .as_str()
                .unwrap()
                .starts_with("data:image/png;base64,")
        );
    }
}

#[tokio::test]
async fn a_text_only_server_stops_the_run_and_cannot_close_the_breaker() {
    let n = counter();
    let k = n.clone();
    let (url, _) = server(move |_, path, b| {
        if path.ends_with("/models") {
            return answer(200, json!({"data": [{"id": "m", "owned_by": "llamacpp"}]}));
        }
        let has_image = b.to_string().contains("image_url");
        match (k.fetch_add(1, Ordering::SeqCst), has_image) {
            (0..=1, _) => answer(500, json!({"error": {"code": 500, "message": "boom", "type": "server_error"}})),
            (_, true) => answer(500, json!({"error": {"code": 500, "message": "image input is not supported - hint: if this is unexpected, you may need to provide the mmproj", "type": "server_error"}})),
            (_, false) => completion("ready", "stop"),
        }
    })
    .await;
    let c = Client::new(ClientConfig { breaker_threshold: 2, retries: 5, ..config(&url) }).unwrap();
    match ask(&c).await {
        Err(e @ VlmError::ImagesUnsupported { .. }) => {
            assert!(e.to_string().contains("--mmproj"), "{e}")
        }
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn nothing_but_busy_for_the_breaker_wait_stops_the_run() {
    let (url, _) =
        server(|_, _, _| answer(503, json!({"error": {"message": "Loading model", "code": 503}})))
            .await;
    let c = Client::new(config(&url)).unwrap();
    match ask(&c).await {
        Err(e @ VlmError::Overloaded { .. }) => {
            assert!(e.to_string().contains("circuit breaker"), "{e}")
        }
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn replies_over_the_cap_are_failed_requests_whether_or_not_their_length_is_announced() {
    for length in [true, false] {
        let (url, log) = server(move |_, _, _| {
            let mut a = completion(&format!("{} Correct", "x".repeat(1 << 20)), "stop");
            a.length = length;
            a
        })
        .await;
        let c = Client::new(ClientConfig { max_reply_bytes: 64 * 1024, ..config(&url) }).unwrap();
        let o = ask(&c).await.unwrap();
        assert_eq!(o.verdict, Verdict::Failed, "length announced: {length}");
        assert!(o.error.unwrap().contains("max_reply_bytes"));
        assert_eq!(chats(&log), 1, "not retried");
    }
}

#[tokio::test]
async fn stored_replies_keep_head_and_tail() {
    let (url, _) = server(|_, _, _| {
        completion(&format!("1. A chair. {} 3. Correct", "y".repeat(50_000)), "stop")
    })
    .await;
    let c = Client::new(ClientConfig { stored_reply_bytes: 1024, ..config(&url) }).unwrap();
    let o = ask(&c).await.unwrap();
    assert_eq!(o.verdict, Verdict::Correct);
    assert!(
        o.reply.len() < 1200
            && o.reply.starts_with("1. A chair.")
            && o.reply.ends_with("3. Correct")
    );
    assert!(o.reply.contains("bytes cut"));
}

#[tokio::test]
async fn a_cut_off_thinking_reply_goes_to_the_follow_up_with_the_servers_constraint() {
    let (url, log) = server(|_, path, b| {
        if path.ends_with("/models") {
            return answer(200, json!({"object": "list", "data": [{"id": "m", "owned_by": "sglang"}]}));
        }
        if b["messages"].as_array().unwrap().len() == 1 {
            // Reasoning quotes both words and is cut: no verdict may come from it.
            answer(200, json!({"choices": [{"message": {"content": null, "reasoning_content": "Answer \"Correct\" or \"Incorrect\"? It looks Correct"}, "finish_reason": "length"}]}))
        } else if b["regex"] == "(Correct|Incorrect)" && b["chat_template_kwargs"]["enable_thinking"] == false {
            completion("Incorrect", "stop")
        } else {
            completion("It depends.", "stop")
        }
    })
    .await;
    let c = Client::new(config(&url)).unwrap();
    let h = c.health().await.unwrap();
    assert_eq!(h.endpoints[0].server, ServerKind::Sglang);
    let o = ask(&c).await.unwrap();
    assert_eq!((o.verdict, o.followup, o.server), (Verdict::Incorrect, true, ServerKind::Sglang));
    assert!(o.reasoning.unwrap().contains("looks Correct"));
    let fu = log.lock().unwrap().last().unwrap().2.clone();
    // No context listed: the follow-up stays within the first request's 512 tokens, most of
    // them for a thinking model's answer.
    let budget = fu["max_tokens"].as_u64().unwrap();
    assert!((256..512).contains(&budget), "a thinking model gets room: {budget}");
    assert!(fu.get("structured_outputs").is_none());
}

/// Tokens the follow-up adds to the first request, at one token per byte (the most a
/// byte-level BPE takes) and the template's allowance, plus its `max_tokens`.
fn followup_tokens(fu: &Value) -> u64 {
    let added: usize = fu["messages"].as_array().unwrap()[1..]
        .iter()
        .map(|m| m["content"].as_str().unwrap().len())
        .sum();
    added as u64 + u64::from(crate::FOLLOWUP_TEMPLATE_TOKENS) + fu["max_tokens"].as_u64().unwrap()
}

#[tokio::test]
async fn the_follow_up_never_needs_more_context_than_the_first_request_had() {
    // A context of 1000 tokens, a first prompt of 488: the first request (max_tokens 512)
    // fills it exactly. Its reply is long and has no verdict.
    let long =
        format!("{} The label may or may not fit.", "The outline is hard to read. ".repeat(60));
    for (listed, thinking) in [(true, false), (true, true), (false, false), (false, true)] {
        let text = long.clone();
        let (url, log) = server(move |_, path, b| {
            if path.ends_with("/models") {
                let mut m = json!({"id": "m", "owned_by": "vllm"});
                if listed {
                    m["max_model_len"] = json!(1000);
                }
                return answer(200, json!({"data": [m]}));
            }
            let first = b["messages"].as_array().unwrap().len() == 1;
            let message = match (first, thinking) {
                (true, false) => json!({"content": text}),
                (true, true) => json!({"content": null, "reasoning": text}),
                (false, _) => json!({"content": "Correct"}),
            };
            answer(
                200,
                json!({"choices": [{"message": message, "finish_reason": "stop"}],
                "usage": {"prompt_tokens": 488, "completion_tokens": 500, "total_tokens": 988}}),
            )
        })
        .await;
        let c = Client::new(config(&url)).unwrap();
        c.health().await.unwrap();
        let o = ask(&c).await.unwrap();
        assert_eq!((o.verdict, o.followup), (Verdict::Correct, true), "{listed} {thinking}");
        let fu = log.lock().unwrap().last().unwrap().2.clone();
        assert!(
            488 + followup_tokens(&fu) <= 1000,
            "listed {listed}, thinking {thinking}: {} tokens over 1000",
            488 + followup_tokens(&fu)
        );
        let prior = fu["messages"][1]["content"].as_str().unwrap();
        assert!(prior.ends_with("may or may not fit."), "the tail is resent: {prior}");
        assert!(fu["max_tokens"].as_u64().unwrap() >= 16);
    }
}

#[tokio::test]
async fn a_listed_context_too_small_for_one_question_stops_before_any_request() {
    let (url, log) = server(|_, path, _| {
        if path.ends_with("/models") {
            return answer(
                200,
                json!({"data": [{"id": "m", "owned_by": "vllm", "max_model_len": 512}]}),
            );
        }
        completion("Correct", "stop")
    })
    .await;
    let c = Client::new(ClientConfig { min_prompt_tokens: 80, ..config(&url) }).unwrap();
    match c.wait_ready(|_| {}).await {
        Err(e @ VlmError::ContextTooSmall { needed: 592, .. }) => {
            let m = e.to_string();
            assert!(m.contains("max_model_len 512") && m.contains("--max-model-len"), "{m}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(chats(&log), 0);
    // Enough context: ready, and the listing is reported.
    let (url, _) = server(|_, _, _| {
        answer(200, json!({"data": [{"id": "m", "owned_by": "vllm", "max_model_len": 4096}]}))
    })
    .await;
    let c = Client::new(ClientConfig { min_prompt_tokens: 80, ..config(&url) }).unwrap();
    assert_eq!(c.wait_ready(|_| {}).await.unwrap().endpoints[0].max_model_len, Some(4096));
}

#[tokio::test]
async fn a_request_refused_for_its_length_stops_every_later_one() {
    let (url, log) = server(|_, _, _| {
        answer(400, json!({"error": {"message": "This model's maximum context length is 600 tokens. However, you requested 900 tokens (388 in the messages, 512 in the completion). Please reduce the length of the messages or completion.", "type": "BadRequestError", "code": 400}}))
    })
    .await;
    let c = Client::new(config(&url)).unwrap();
    match ask(&c).await {
        Err(e @ VlmError::ContextTooSmall { .. }) => {
            assert!(e.to_string().contains("maximum context length is 600"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(chats(&log), 1, "not retried");
    assert!(matches!(ask(&c).await, Err(VlmError::ContextTooSmall { .. })));
    assert_eq!(chats(&log), 1, "nothing more is sent");
}

#[tokio::test]
async fn the_breaker_names_a_refused_connection() {
    // Nothing listens: every attempt and every probe is refused.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    drop(listener);
    let c = Client::new(ClientConfig {
        breaker_threshold: 2,
        retries: 10,
        ..config(&format!("http://{addr}/v1"))
    })
    .unwrap();
    match ask(&c).await {
        Err(e @ VlmError::BreakerOpen { .. }) => {
            let m = e.to_string();
            assert!(m.contains("connection refused"), "{m}");
            assert!(!m.contains("still fails requests"), "{m}");
        }
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn a_server_still_loading_is_waited_for() {
    // llama-server: 503 "Loading model" on every route, then ready.
    let n = counter();
    let k = n.clone();
    let (url, _) = server(move |_, _, _| {
        if k.fetch_add(1, Ordering::SeqCst) < 3 {
            answer(503, json!({"error": {"message": "Loading model", "type": "unavailable_error", "code": 503}}))
        } else {
            answer(200, json!({"data": [{"id": "x.gguf", "aliases": ["m"], "owned_by": "llamacpp"}]}))
        }
    })
    .await;
    let c = Client::new(config(&url)).unwrap();
    let mut told = Vec::new();
    let h = c.wait_ready(|m| told.push(m.to_string())).await.unwrap();
    assert_eq!(h.endpoints[0].server, ServerKind::Llamacpp);
    assert_eq!(h.endpoints[0].serves.as_deref(), Some("m"));
    assert!(told[0].contains("Loading model"), "{told:?}");
    // vLLM: the port is closed while loading.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    drop(listener);
    let url = format!("http://{addr}/v1");
    let c = Client::new(ClientConfig { ready_timeout: Duration::from_millis(300), ..config(&url) })
        .unwrap();
    match c.wait_ready(|_| {}).await {
        Err(e @ VlmError::NotReady { .. }) => {
            assert!(e.to_string().contains("connection refused"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(400)).await;
        let l = TcpListener::bind(addr).await.unwrap();
        serve_on(
            l,
            Arc::new(|_: &str, _: &str, _: &Value| {
                answer(200, json!({"data": [{"id": "m", "owned_by": "vllm"}]}))
            }),
            Arc::default(),
        )
        .await;
    });
    let c = Client::new(config(&url)).unwrap();
    assert_eq!(c.wait_ready(|_| {}).await.unwrap().endpoints[0].server, ServerKind::Vllm);
}

#[tokio::test]
async fn a_wrong_base_url_and_a_missing_model_are_told_apart() {
    let (url, _) = server(|_, path, _| match path {
        "/models" => answer(404, json!({"detail": "Not Found"})),
        "/v1/models" => answer(200, json!({"object": "list", "data": [{"id": "qwen3-vl:8b-instruct", "owned_by": "library"}]})),
        "/api/version" => answer(200, json!({"version": "0.12.0"})),
        _ => answer(404, json!({"error": {"message": "model 'qwen3-vl' not found", "type": "not_found_error", "param": null, "code": null}})),
    })
    .await;
    let root = url.trim_end_matches("/v1").to_string();
    let c = Client::new(config(&root)).unwrap();
    match c.health().await {
        Err(e @ VlmError::WrongBaseUrl { .. }) => {
            assert!(e.to_string().contains("missing /v1"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    let c = Client::new(ClientConfig { model: "qwen3-vl".into(), ..config(&url) }).unwrap();
    match c.health().await {
        Err(e @ VlmError::ModelNotFound { .. }) => {
            assert!(e.to_string().contains("qwen3-vl:8b-instruct"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    let c =
        Client::new(ClientConfig { model: "qwen3-vl:8b-instruct".into(), ..config(&url) }).unwrap();
    let h = c.health().await.unwrap();
    assert_eq!(
        (h.endpoints[0].server, h.endpoints[0].detected),
        (ServerKind::Ollama, Some(ServerKind::Ollama))
    );
}
