//! Stage `verify` against the test server behaving like each real server (vLLM, SGLang,
//! llama-server, Ollama): instruct and thinking replies, truncation, follow-up constraints,
//! start-up, text-only servers, wrong base URLs, Ollama's queue, model names, capped replies.
//! Every verdict is checked against the test server's judge, run again here on the crop the
//! server was sent.

use std::path::{Path, PathBuf};

use crate::util::*;
use testkit::{Profile, Rule, ServerOptions, Style, TestServer, judge};

const ONE: &str = "synth/scene_0000/pano_00";

/// A server like `profile`, and the model name a user would configure for it.
fn server(
    profile: Profile,
    style: Style,
    tweak: impl FnOnce(&mut ServerOptions),
) -> (TestServer, String) {
    let mut o = ServerOptions { profile, style, ..ServerOptions::default() };
    let (served, configured) = match profile {
        Profile::Ollama => ("qwen3-vl:8b-instruct", "qwen3-vl:8b-instruct"),
        Profile::Llamacpp => {
            o.aliases = vec!["qwen3-vl".into()];
            ("Qwen3VL-8B-Instruct-Q4_K_M.gguf", "qwen3-vl")
        }
        _ => ("Qwen/Qwen3-VL-8B-Instruct", "Qwen/Qwen3-VL-8B-Instruct"),
    };
    tweak(&mut o);
    (TestServer::start_with(0, served, o).unwrap(), configured.to_string())
}

fn run_with(w: &Path, url: &str, model: &str, extra: &[&str]) -> std::process::Output {
    Curate::fixtures_run(&root().join("fixtures/synth"), w)
        .args(["--filter", ONE])
        .vlm(url)
        .set(&format!("verify.model={model}"))
        .set("verify.backoff_base_s=0.05")
        .set("verify.backoff_max_s=0.2")
        .args(extra)
        .output()
        .0
}

/// `(item directory, record)` for every verdict.
fn records(w: &Path) -> Vec<(PathBuf, serde_json::Value)> {
    let mut out = Vec::new();
    for (k, v) in tree(&w.join("work")) {
        if let Some(item) = k.strip_suffix("verify/verdicts.jsonl") {
            for line in String::from_utf8(v).unwrap().lines() {
                out.push((w.join("work").join(item), serde_json::from_str(line).unwrap()));
            }
        }
    }
    out
}

/// What the judge says about the crop the server was sent.
fn judged(item: &Path, r: &serde_json::Value) -> &'static str {
    let crop = rgb(&item.join(r["crop"].as_str().unwrap()));
    let j = judge(crop.as_raw(), crop.width() as usize, crop.height() as usize);
    if j.class == r["label"].as_str() { "correct" } else { "incorrect" }
}

/// Every mask has a final verdict equal to the judge's.
fn assert_judged(w: &Path, what: &str) -> Vec<serde_json::Value> {
    let recs = records(w);
    assert!(!recs.is_empty(), "{what}: no verdicts");
    for (item, r) in &recs {
        assert_eq!(r["verdict"], judged(item, r), "{what}: {r}");
    }
    recs.into_iter().map(|(_, r)| r).collect()
}

const PROFILES: [Profile; 4] = [Profile::Vllm, Profile::Sglang, Profile::Llamacpp, Profile::Ollama];

fn name(p: Profile) -> &'static str {
    match p {
        Profile::Vllm => "vllm",
        Profile::Sglang => "sglang",
        Profile::Llamacpp => "llamacpp",
        Profile::Ollama => "ollama",
        Profile::Generic => "openai",
    }
}

#[test]
fn every_profile_gives_the_judges_verdicts_for_instruct_and_thinking_replies() {
    for profile in PROFILES {
        for (style, inline) in
            [(Style::Instruct, false), (Style::Thinking, false), (Style::Thinking, true)]
        {
            let (srv, model) = server(profile, style, |o| o.inline_think = inline);
            let t = tmp();
            let w = t.path().join("W");
            let what = format!("{profile:?} {style:?} inline={inline}");
            let o = run_with(&w, &srv.base_url(), &model, &[]);
            assert_eq!(code(&o), 0, "{what}: {}", text(&o.stderr));
            let recs = assert_judged(&w, &what);
            // The final answer decides on its own: no follow-up, and never the reasoning,
            // which leans the other way.
            assert_eq!(srv.followups().0, 0, "{what}");
            for r in &recs {
                assert_eq!(r["server"], name(profile), "{what}: {r}");
                assert!(r["usage"]["completion_tokens"].as_u64().unwrap() > 0, "{what}: {r}");
                if style == Style::Thinking {
                    assert!(
                        r["reasoning"].as_str().unwrap().contains("seems right"),
                        "{what}: {r}"
                    );
                }
            }
            // Token usage is in the run record.
            let runs: Vec<_> = tree(&w.join("runs")).into_keys().collect();
            let last = json(&w.join("runs").join(runs.last().unwrap()));
            let used = &last["totals"]["verify"]["stats"];
            assert!(used["completion_tokens"].as_f64().unwrap() > 0.0, "{what}: {used}");
            assert!(used["prompt_tokens"].as_f64().unwrap() > 0.0, "{what}: {used}");
        }
    }
}

#[test]
fn a_reply_cut_by_length_or_without_a_verdict_gets_a_follow_up_with_each_profiles_constraint() {
    for profile in PROFILES {
        for (style, ignores_off, rule) in [
            (Style::Thinking, false, "length"),
            (Style::Thinking, true, "length"),
            (Style::Instruct, false, "length"),
            (Style::Instruct, false, "noverdict"),
        ] {
            let (srv, model) = server(profile, style, |o| o.ignores_thinking_off = ignores_off);
            srv.set_rules(vec![Rule::parse(rule).unwrap()]);
            let t = tmp();
            let w = t.path().join("W");
            let what = format!("{profile:?} {style:?} {rule} ignores_thinking_off={ignores_off}");
            let o = run_with(&w, &srv.base_url(), &model, &[]);
            assert_eq!(code(&o), 0, "{what}: {}", text(&o.stderr));
            let recs = assert_judged(&w, &what);
            assert!(recs.iter().all(|r| r["followup"] == true), "{what}");
            let (asked, constrained, off) = srv.followups();
            assert_eq!(asked, recs.len() as u64, "{what}: one follow-up per mask");
            assert_eq!(
                constrained, asked,
                "{what}: every follow-up carries the server's own constraint"
            );
            assert_eq!(off, asked, "{what}: and its thinking-off switch");
        }
    }
}

#[test]
fn a_server_still_loading_is_waited_for() {
    for profile in [Profile::Vllm, Profile::Llamacpp] {
        let (srv, model) = server(profile, Style::Instruct, |o| o.loading_ms = 1500);
        let t = tmp();
        let w = t.path().join("W");
        let o = run_with(&w, &srv.base_url(), &model, &[]);
        assert_eq!(code(&o), 0, "{profile:?}: {}", text(&o.stderr));
        assert!(
            text(&o.stderr).contains("waiting for the VLM server"),
            "{profile:?}: {}",
            text(&o.stderr)
        );
        assert_judged(&w, &format!("{profile:?} after loading"));
    }
    // Still loading at the deadline: the run stops before any work, saying so.
    let (srv, model) = server(Profile::Llamacpp, Style::Instruct, |o| o.loading_ms = 60_000);
    let t = tmp();
    let w = t.path().join("W");
    let o = run_with(&w, &srv.base_url(), &model, &["--set", "verify.ready_timeout_s=1"]);
    assert_eq!(code(&o), 2);
    assert!(
        text(&o.stderr).contains("still loading") && text(&o.stderr).contains("Loading model"),
        "{}",
        text(&o.stderr)
    );
    assert!(!w.join("work").exists());
}

#[test]
fn a_text_only_server_stops_the_run_with_the_reason() {
    let (srv, model) = server(Profile::Llamacpp, Style::Instruct, |o| o.no_vision = true);
    let t = tmp();
    let w = t.path().join("W");
    let o = run_with(&w, &srv.base_url(), &model, &[]);
    assert_eq!(code(&o), 2);
    let err = text(&o.stderr);
    assert!(err.contains("does not take images") && err.contains("--mmproj"), "{err}");
    assert!(!w.join("work").exists(), "nothing ran");
    assert_eq!(srv.chat_requests(), 0);
}

#[test]
fn a_wrong_base_url_is_reported_as_such() {
    let (srv, model) = server(Profile::Vllm, Style::Instruct, |_| {});
    let t = tmp();
    let w = t.path().join("W");
    let without_v1 = srv.base_url().trim_end_matches("/v1").to_string();
    let o = run_with(&w, &without_v1, &model, &[]);
    assert_eq!(code(&o), 2);
    assert!(text(&o.stderr).contains("missing /v1"), "{}", text(&o.stderr));
    assert!(!w.join("work").exists());
}

#[test]
fn ollama_serves_one_at_a_time_and_its_full_queue_is_backed_off_from() {
    // The first request loads the model; meanwhile more than OLLAMA_MAX_QUEUE requests
    // wait and the rest get 503 without Retry-After. A default run still finishes.
    let (srv, model) = server(Profile::Ollama, Style::Instruct, |o| {
        o.loading_ms = 400;
        o.max_queue = 2;
    });
    let t = tmp();
    let w = t.path().join("W");
    let o = run_with(&w, &srv.base_url(), &model, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let recs = assert_judged(&w, "ollama queue");
    assert!(srv.chat_requests() > recs.len() as u64, "some requests were refused and asked again");
    assert!(recs.iter().any(|r| r["attempts"].as_u64().unwrap() > 1));
}

#[test]
fn model_aliases_and_latest_tags_are_accepted_and_a_missing_model_is_refused() {
    let t = tmp();
    // Ollama: `qwen3-vl` means `qwen3-vl:latest`.
    let srv = TestServer::start_with(
        0,
        "qwen3-vl:latest",
        ServerOptions { profile: Profile::Ollama, ..ServerOptions::default() },
    )
    .unwrap();
    let o = run_with(&t.path().join("A"), &srv.base_url(), "qwen3-vl", &[]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    // ... but `qwen3-vl:8b` is another tag.
    let o = run_with(&t.path().join("B"), &srv.base_url(), "qwen3-vl:8b", &[]);
    assert_eq!(code(&o), 2);
    assert!(
        text(&o.stderr).contains("model `qwen3-vl:8b` is not served")
            && text(&o.stderr).contains("qwen3-vl:latest"),
        "{}",
        text(&o.stderr)
    );
    // llama-server: any alias; without one, the id is the model file, and its name will do.
    let (srv, _) = server(Profile::Llamacpp, Style::Instruct, |o| o.aliases.push("qwen".into()));
    for (i, m) in ["qwen3-vl", "qwen"].into_iter().enumerate() {
        let o = run_with(&t.path().join(format!("C{i}")), &srv.base_url(), m, &[]);
        assert_eq!(code(&o), 0, "{m}: {}", text(&o.stderr));
    }
    let o = run_with(&t.path().join("D"), &srv.base_url(), "llava", &[]);
    assert_eq!(code(&o), 2, "{}", text(&o.stderr));
    let opts = ServerOptions { profile: Profile::Llamacpp, ..ServerOptions::default() };
    let srv = TestServer::start_with(0, "/models/Qwen3VL-8B-Instruct-Q4_K_M.gguf", opts).unwrap();
    let o = run_with(&t.path().join("F"), &srv.base_url(), "Qwen3VL-8B-Instruct-Q4_K_M.gguf", &[]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    // vLLM: the model path is not the served name.
    let srv = TestServer::start_with(
        0,
        "qwen",
        ServerOptions { profile: Profile::Vllm, ..ServerOptions::default() },
    )
    .unwrap();
    let o = run_with(&t.path().join("E"), &srv.base_url(), "Qwen/Qwen3-VL-8B-Instruct", &[]);
    assert_eq!(code(&o), 2);
    assert!(text(&o.stderr).contains("is not served"), "{}", text(&o.stderr));
}

#[test]
fn a_huge_reply_is_a_failed_request_and_nothing_large_is_written() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    srv.set_rules(vec![Rule::parse("huge:bytes=10000000:label=door").unwrap()]);
    let t = tmp();
    let w = t.path().join("W");
    let o = run_with(&w, &srv.base_url(), "curate-test-vlm", &[]);
    assert_eq!(code(&o), 3, "{}", text(&o.stderr));
    let recs = records(&w);
    let doors: Vec<_> = recs.iter().filter(|(_, r)| r["label"] == "door").collect();
    assert!(!doors.is_empty());
    for (_, r) in doors {
        assert_eq!(r["verdict"], "failed");
        assert!(r["error"].as_str().unwrap().contains("max_reply_bytes"), "{r}");
    }
    let written: usize = tree(&w.join("work")).values().map(Vec::len).sum();
    assert!(written < 5_000_000, "{written} bytes written");
    // Memory stays flat: a reply 20 times larger does not raise the run's peak RSS (a client
    // that read whole replies would hold 200 MB per request in flight).
    let peak = |w: &Path| latest_run(w)["peak_rss_kib"].as_u64().unwrap();
    srv.set_rules(vec![Rule::parse("huge:bytes=200000000:label=door").unwrap()]);
    let w2 = t.path().join("W2");
    let o = run_with(&w2, &srv.base_url(), "curate-test-vlm", &[]);
    assert_eq!(code(&o), 3, "{}", text(&o.stderr));
    let (small, large) = (peak(&w), peak(&w2));
    eprintln!("peak RSS: {small} KiB (10 MB replies), {large} KiB (200 MB replies)");
    // The margin: the run's peak beside other tests varies by about 65 MiB on its own (seen
    // in CI: 625 MiB once, 690 MiB alone, with 10 MB replies), while a client that held one
    // 200 MB reply would add at least 190 MiB.
    assert!(
        large < small + 128 * 1024,
        "peak RSS {small} KiB with 10 MB replies, {large} KiB with 200 MB"
    );
}

#[test]
fn schema_answers_reach_every_profile_through_its_own_mechanism() {
    for profile in PROFILES {
        for style in [Style::Instruct, Style::Thinking] {
            let (srv, model) = server(profile, style, |_| {});
            let t = tmp();
            let w = t.path().join("W");
            let what = format!("{profile:?} {style:?} schema");
            let o = run_with(&w, &srv.base_url(), &model, &["--set", "verify.answer=\"schema\""]);
            assert_eq!(code(&o), 0, "{what}: {}", text(&o.stderr));
            let recs = assert_judged(&w, &what);
            // The server read the schema where it reads one, so every answer is the JSON
            // object and none needs the follow-up.
            assert_eq!(srv.schema_answers(), recs.len() as u64, "{what}");
            assert_eq!(srv.followups().0, 0, "{what}");
            for r in &recs {
                let reply: serde_json::Value =
                    serde_json::from_str(r["reply"].as_str().unwrap()).unwrap();
                assert!(
                    reply["reasoning"].is_string() && reply["answer"].is_string(),
                    "{what}: {r}"
                );
            }
        }
    }
}
