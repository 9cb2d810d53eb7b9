//! The verdict question: faults, the judge, the follow-up and the reply styles.

use super::*;

/// Words a thinking model spends reasoning before a follow-up answer when thinking is on.
pub(super) const FOLLOWUP_THINKING_WORDS: usize = 40;

/// Answers one chat completion: the class question, the verdict question, or its follow-up,
/// with the faults the rules inject.
pub(super) async fn chat(state: &State, body: &[u8]) -> Option<Reply> {
    let n = state.chat_requests.fetch_add(1, Ordering::SeqCst);
    let p = state.options.profile;
    let Ok(v) = serde_json::from_slice::<Value>(body) else {
        return error(p, 400, "request body is not JSON");
    };
    let (question, image, has_image) = parts(&v);
    let mut req = Req { prompt: prompt_tokens(&v), cap: None };
    if p == Profile::Vllm
        && let Err(msg) = vllm_context(state, &v, &mut req)
    {
        return error(p, 400, &msg);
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
    if let Some(refusal) = unknown_model(state, &v) {
        return refusal;
    }
    if has_image && state.options.no_vision {
        return error(
            p,
            500,
            "image input is not supported - hint: if this is unexpected, you may need to provide the mmproj",
        );
    }
    let followup = v.get("messages").and_then(Value::as_array).is_some_and(|m| m.len() >= 3);
    if let Some(reply) = transport_fault(p, &v, &active, followup).await {
        return reply;
    }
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
        return followup_reply(state, &req, &v, word, other);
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
    if let Some(reply) = content_fault(state, &req, &active, &steps, &trace, word) {
        return reply;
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

/// vLLM (0.32) against its context: max_tokens above it, or a prompt longer than it, is
/// refused; a prompt that leaves less than max_tokens gets its completion cut to what is
/// left (`req.cap`).
fn vllm_context(state: &State, v: &Value, req: &mut Req) -> Result<(), String> {
    let prompt = req.prompt;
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
        return Err(msg);
    }
    if prompt + max_tokens > limit {
        req.cap = Some(limit - prompt);
        state.context_cut.fetch_add(1, Ordering::SeqCst);
    }
    Ok(())
}

/// The 404 each server gives for a model it does not serve.
fn unknown_model(state: &State, v: &Value) -> Option<Option<Reply>> {
    let p = state.options.profile;
    let model = v.get("model").and_then(Value::as_str).unwrap_or("");
    if model_ok(state, model) {
        return None;
    }
    let msg = match p {
        Profile::Ollama => format!("model '{model}' not found"),
        Profile::Vllm => {
            format!("The model `{model}` does not exist. Valid aliases: {}.", state.model)
        }
        _ => format!("The model `{model}` does not exist."),
    };
    Some(error(p, 404, &msg))
}

/// Faults that answer before the model does: hangs, drops, rate limits, statuses,
/// malformed JSON, a server without the follow-up's constraint field.
async fn transport_fault(
    p: Profile,
    v: &Value,
    active: &[Fault],
    followup: bool,
) -> Option<Option<Reply>> {
    for f in active {
        match f {
            Fault::Hang => {
                tokio::time::sleep(Duration::from_secs(3600)).await;
                return Some(None);
            }
            Fault::Drop => return Some(None),
            Fault::TooManyRequests(s) => {
                let body = json!({"error": {"message": "rate limited", "code": 429}}).to_string();
                return Some(Some(Reply { retry_after: Some(*s), ..Reply::json(429, body) }));
            }
            Fault::Status(code) => return Some(error(p, *code, "injected failure")),
            Fault::MalformedJson => {
                return Some(Some(Reply::json(200, "{\"choices\": [ this is not json".into())));
            }
            Fault::NoChoiceSupport if followup && v.get("structured_outputs").is_some() => {
                return Some(error(p, 400, "unknown field structured_outputs"));
            }
            _ => {}
        }
    }
    None
}

fn plain(text: &str) -> Value {
    json!({"role": "assistant", "content": text})
}

/// The follow-up's answer: the bare word or `{"verdict": …}` where the constraint is
/// honoured, a ramble where it is not; a thinking model reasons first (and runs out of
/// budget when the client leaves too little).
fn followup_reply(state: &State, req: &Req, v: &Value, word: &str, other: &str) -> Option<Reply> {
    let p = state.options.profile;
    let thinking = state.options.style == Style::Thinking;
    state.followups.fetch_add(1, Ordering::SeqCst);
    let constraint = honoured_constraint(p, v);
    if constraint.is_some() {
        state.followups_constrained.fetch_add(1, Ordering::SeqCst);
    }
    let off = thinking_off(p, v);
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
            let cut: String = trace.split_whitespace().take(budget).collect::<Vec<_>>().join(" ");
            return Some(Reply::json(
                200,
                completion(state, req, with_reasoning(state, &cut, None), "length"),
            ));
        }
        return Some(Reply::json(
            200,
            completion(state, req, with_reasoning(state, &trace, Some(&answer)), "stop"),
        ));
    }
    Some(Reply::json(200, completion(state, req, plain(&answer), "stop")))
}

/// Faults in what the model says: null content, cut replies, no verdict, HTML, rambling,
/// huge replies.
fn content_fault(
    state: &State,
    req: &Req,
    active: &[Fault],
    steps: &str,
    trace: &str,
    word: &str,
) -> Option<Option<Reply>> {
    let thinking = state.options.style == Style::Thinking;
    let reply = |message: Value, finish: &str| {
        Some(Some(Reply::json(200, completion(state, req, message, finish))))
    };
    for f in active {
        match f {
            Fault::NullContent => {
                return reply(json!({"role": "assistant", "content": null}), "stop");
            }
            Fault::Truncated if thinking => {
                let cut = trace[..trace.len() * 2 / 3].to_string();
                return reply(with_reasoning(state, &cut, None), "length");
            }
            Fault::Truncated => return reply(plain(&steps[..steps.len() / 2]), "length"),
            Fault::NoVerdict if thinking => {
                let message = with_reasoning(state, trace, Some("Let me think about the label."));
                return reply(message, "stop");
            }
            Fault::NoVerdict => return reply(plain(steps), "stop"),
            Fault::Html => {
                let text = "<script>document.title='pwned'</script><img src=x onerror=\"document.body.dataset.pwned='1'\"> <b>bold</b> Incorrect";
                return reply(plain(text), "stop");
            }
            Fault::Ramble(n) => {
                let line = "The outlined region is hard to make out at this size. ";
                let text: String = line.repeat(*n as usize / line.len() + 1)[..*n as usize].into();
                return reply(plain(&text), "stop");
            }
            Fault::Huge(n) => {
                let pad = "x".repeat(*n as usize);
                return reply(plain(&format!("{pad} {word}")), "stop");
            }
            _ => {}
        }
    }
    None
}
