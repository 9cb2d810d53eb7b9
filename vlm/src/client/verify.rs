//! The verdict question: the first request, the context check, and the constrained
//! follow-up when the answer cannot be read.

use super::*;

impl Client {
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

    pub(super) async fn verify_inner(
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
        if let Some(err) = self.context_too_small(&usage, &endpoint.0) {
            return Err(self.break_with(err));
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
            let (prior, budget) =
                self.followup_prior(&text, reasoning.as_deref(), &usage, thinking);
            let sampling = &self.cfg.sampling;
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

    /// vLLM does not refuse a prompt that leaves less than max_tokens of its context: it
    /// cuts the completion to what is left. The configured reply length cannot be had, and
    /// every question is about as long, so the run stops with the reason.
    fn context_too_small(&self, usage: &Usage, url: &str) -> Option<VlmError> {
        let max_tokens = u64::from(self.cfg.sampling.max_tokens);
        let ctx = self.listed_context()?;
        let p = usage.prompt_tokens;
        (p > 0 && p + max_tokens > ctx).then(|| VlmError::ContextTooSmall {
            url: url.to_string(),
            detail: format!(
                "a question took {p} prompt tokens (the crop and the question), which with verify.max_tokens {max_tokens} makes {}, more than the max_model_len {ctx} it lists (it would cut the replies short)",
                p + max_tokens
            ),
            needed: p + max_tokens,
        })
    }

    /// What the follow-up resends of the first reply, and its token budget. It must fit
    /// where the first request did: it resends the image and the question, so only the
    /// tail of the reply (where a verdict would be) goes with it, within what the context
    /// leaves (see `followup_room`).
    fn followup_prior(
        &self,
        text: &str,
        reasoning: Option<&str>,
        usage: &Usage,
        thinking: bool,
    ) -> (String, u32) {
        let keep = self.cfg.stored_reply_bytes;
        let answer = answer_text(text).map(str::trim).unwrap_or("");
        let sampling = &self.cfg.sampling;
        let room = match (self.listed_context(), usage.prompt_tokens) {
            (Some(ctx), p) if p > 0 => u32::try_from(ctx.saturating_sub(p)).unwrap_or(u32::MAX),
            _ => sampling.max_tokens,
        };
        let (prior_bytes, budget) = followup_room(room, sampling.max_tokens, thinking);
        let prior = if answer.is_empty() {
            tail_text(reasoning.unwrap_or(""), prior_bytes.min(keep))
        } else {
            tail_text(answer, prior_bytes.min(keep))
        };
        (prior, budget)
    }
}
