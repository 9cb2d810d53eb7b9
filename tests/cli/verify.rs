//! Stage `verify` against the test VLM server: verdicts, faults, reruns, the cache, and the
//! crops it renders.

use std::path::{Path, PathBuf};

use crate::util::*;
use testkit::{Rule, TestServer};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn server() -> TestServer {
    TestServer::start(0, "curate-test-vlm").unwrap()
}

/// Runs the pipeline on `filter` against `srv`, with extra `--set`s.
fn pipeline(w: &Path, filter: &str, srv: &TestServer, extra: &[&str]) -> std::process::Output {
    let cfg = root().join("configs/fixtures.toml");
    let input = root().join("fixtures/synth");
    let url = format!("verify.base_url={}", srv.base_url());
    let mut args: Vec<String> = [
        "run",
        "--input",
        s(&input),
        "--out",
        s(w),
        "--config",
        s(&cfg),
        "--filter",
        filter,
        "--set",
        &url,
        "--set",
        "verify.backoff_base_s=0.05",
        "--set",
        "verify.backoff_max_s=0.2",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    args.extend(extra.iter().map(|a| a.to_string()));
    run(curate().args(&args))
}

fn verdicts(w: &Path) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    for (k, v) in tree(&w.join("work")) {
        if k.ends_with("verify/verdicts.jsonl") {
            for line in String::from_utf8(v).unwrap().lines() {
                out.push(serde_json::from_str(line).unwrap());
            }
        }
    }
    out
}

#[test]
fn the_confused_class_is_removed_correct_masks_are_kept_and_eval_reports_it() {
    let srv = server();
    let t = tmp();
    let w = t.path().join("W");
    let o = pipeline(&w, "synth/*", &srv, &[]);
    assert_eq!(code(&o), 0);
    let v = verdicts(&w);
    let confused: Vec<_> = v.iter().filter(|r| r["label"] == "refrigerator").collect();
    let others: Vec<_> = v.iter().filter(|r| r["label"] != "refrigerator").collect();
    assert!(!confused.is_empty());
    let removed = confused.iter().filter(|r| r["removed"] == true).count();
    assert!(
        removed * 10 >= confused.len() * 8,
        "confused class mostly removed: {removed}/{}",
        confused.len()
    );
    let kept = others.iter().filter(|r| r["removed"] == false).count();
    assert!(kept * 10 >= others.len() * 9, "correct masks mostly kept: {kept}/{}", others.len());
    for r in &v {
        for k in ["mask", "label", "verdict", "reply", "model", "latency_ms", "attempts", "crop"] {
            assert!(!r[k].is_null(), "{k} in {r}");
        }
        assert!(w.join("work/synth").read_dir().is_ok());
    }
    let o = curate_out(&[
        "eval",
        "--out",
        s(&w),
        "--gt",
        s(&fixture("synth")),
        "--dataset",
        "synth",
        "--json",
    ]);
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(e["stage"], "verified");
    let ver = &e["verifier"];
    assert!(ver["mislabeled"].as_u64().unwrap() >= confused.len() as u64, "{ver}");
    assert!(ver["wrong_removed"].as_u64().unwrap() >= removed as u64);
    assert!(ver["correct_removed_fraction"].as_f64().unwrap() < 0.1, "{ver}");
    let manifest = std::fs::read_to_string(w.join("labels/manifest.jsonl")).unwrap();
    assert_eq!(manifest.lines().count(), 6);
    // Right after the run, status (judged against the run's saved config) has every stage done.
    let o = curate_out(&["status", "--out", s(&w), "--json"]);
    let st: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for stage in ["project", "sam3", "panst3r", "match", "verify", "export"] {
        assert_eq!(st["stages"][stage]["done"], 6, "{stage}: {st}");
    }
    assert!(manifest.contains("\"label_source\":\"verified\""));
}

/// A fault, and whether it must leave some masks `failed` (retries exhausted).
fn fault_case(rule: &str, extra: &[&str]) -> (Vec<serde_json::Value>, i32, u64) {
    let srv = server();
    srv.set_rules(vec![Rule::parse(rule).unwrap()]);
    let t = tmp();
    let w = t.path().join("W");
    let o = pipeline(&w, "synth/scene_0000/pano_00", &srv, extra);
    let v = verdicts(&w);
    let sent = srv.chat_requests();
    // Every mask ends in one of the four states; a failure is never a verdict.
    for r in &v {
        let verdict = r["verdict"].as_str().unwrap();
        assert!(["correct", "incorrect", "unparsed", "failed"].contains(&verdict), "{r}");
        if verdict == "failed" {
            assert!(r["error"].is_string(), "{r}");
            assert_eq!(r["removed"], false);
        }
    }
    // Rerun without faults: only the failed masks are asked again; then nothing.
    let failed = v.iter().filter(|r| r["verdict"] == "failed").count() as u64;
    srv.set_rules(vec![]);
    srv.reset_counts();
    let o2 = pipeline(&w, "synth/scene_0000/pano_00", &srv, extra);
    assert_eq!(code(&o2), 0, "{rule}: clean rerun finishes");
    assert_eq!(
        srv.chat_requests(),
        failed,
        "{rule}: the rerun asks only for the {failed} failed masks"
    );
    srv.reset_counts();
    let o3 = pipeline(&w, "synth/scene_0000/pano_00", &srv, &[extra, &["--force"]].concat());
    assert_eq!(code(&o3), 0);
    assert_eq!(srv.chat_requests(), 0, "{rule}: a forced clean rerun asks nothing (all cached)");
    (v, code(&o), sent)
}

#[test]
fn transient_faults_are_retried_into_real_verdicts() {
    // The first requests fail; their retries (later requests) succeed.
    for rule in [
        "429:first=6:retry_after=0",
        "500:first=6",
        "503:first=6",
        "malformed:first=6",
        "drop:first=6",
        "latency:ms=50",
    ] {
        let (v, code, sent) = fault_case(rule, &[]);
        assert_eq!(code, 0, "{rule}");
        assert!(
            v.iter().all(|r| r["verdict"] == "correct" || r["verdict"] == "incorrect"),
            "{rule}: {v:?}"
        );
        assert!(
            sent > v.len() as u64 || rule.starts_with("latency"),
            "{rule}: retries were sent ({sent})"
        );
        assert!(
            v.iter().any(|r| r["attempts"].as_u64().unwrap() > 1) || rule.starts_with("latency"),
            "{rule}"
        );
    }
}

#[test]
fn replies_without_a_verdict_get_the_constrained_follow_up() {
    for rule in ["null:every=1", "length:every=1", "noverdict:every=1"] {
        let (v, code, _) = fault_case(rule, &[]);
        assert_eq!(code, 0, "{rule}");
        assert!(v.iter().all(|r| r["followup"] == true), "{rule}");
        assert!(
            v.iter().all(|r| r["verdict"] == "correct" || r["verdict"] == "incorrect"),
            "{rule}"
        );
    }
    // A server without vLLM's `choice` (SGLang-like): the JSON-schema follow-up is used.
    let srv = server();
    srv.set_rules(vec![Rule::parse("noverdict").unwrap(), Rule::parse("nochoice").unwrap()]);
    let t = tmp();
    let o = pipeline(&t.path().join("W"), "synth/scene_0000/pano_00", &srv, &[]);
    assert_eq!(code(&o), 0);
    assert!(
        verdicts(&t.path().join("W"))
            .iter()
            .all(|r| r["verdict"] != "unparsed" && r["verdict"] != "failed")
    );
}

#[test]
fn permanent_failures_and_hangs_end_as_failed_never_as_correct() {
    // Every request about doors fails: those masks end `failed`, the item is not finished
    // (exit 3), and no label is exported for it until a rerun succeeds.
    let (v, code, _) = fault_case("500:label=door", &[]);
    assert_eq!(code, 3);
    let doors: Vec<_> = v.iter().filter(|r| r["label"] == "door").collect();
    assert!(!doors.is_empty() && doors.iter().all(|r| r["verdict"] == "failed"));
    assert!(v.iter().filter(|r| r["label"] != "door").all(|r| r["verdict"] != "failed"));
    // A hanging server: the request timeout fires, then the retries; `failed` again.
    let (v, code, _) = fault_case(
        "hang:label=door",
        &["--set", "verify.timeout_s=0.5", "--set", "verify.retries=1"],
    );
    assert_eq!(code, 3);
    assert!(v.iter().filter(|r| r["label"] == "door").all(|r| r["verdict"] == "failed" && r["error"].as_str().unwrap().contains("timed out")));
    // A request the server rejects (400) is not retried and fails.
    let (v, code, _) = fault_case("400:label=door", &[]);
    assert_eq!(code, 3);
    assert!(
        v.iter()
            .filter(|r| r["label"] == "door")
            .all(|r| r["attempts"] == 1 && r["verdict"] == "failed")
    );
}

#[test]
fn a_server_that_is_down_or_serves_another_model_stops_the_run_before_any_work() {
    let t = tmp();
    let w = t.path().join("W");
    let cfg = root().join("configs/fixtures.toml");
    let input = root().join("fixtures/synth");
    // Nothing listens on this port.
    let o = curate_out(&[
        "run",
        "--input",
        s(&input),
        "--out",
        s(&w),
        "--config",
        s(&cfg),
        "--set",
        "verify.base_url=http://127.0.0.1:9/v1",
        "--set",
        "verify.ready_timeout_s=1",
    ]);
    assert_eq!(code(&o), 2);
    assert!(
        text(&o.stderr).contains("unreachable") && text(&o.stderr).contains("verify.base_url"),
        "{}",
        text(&o.stderr)
    );
    assert!(!w.join("work").exists(), "nothing ran");
    let srv = server();
    let url = format!("verify.base_url={}", srv.base_url());
    let o = curate_out(&[
        "run",
        "--input",
        s(&input),
        "--out",
        s(&w),
        "--config",
        s(&cfg),
        "--set",
        &url,
        "--set",
        "verify.model=Qwen/Qwen3-VL-8B-Instruct",
    ]);
    assert_eq!(code(&o), 2);
    assert!(
        text(&o.stderr).contains("model `Qwen/Qwen3-VL-8B-Instruct` is not served")
            && text(&o.stderr).contains("curate-test-vlm"),
        "{}",
        text(&o.stderr)
    );
    assert!(!w.join("work").exists());
}

#[test]
fn a_server_that_dies_mid_run_opens_the_breaker_and_keeps_what_was_done() {
    let srv = server();
    let t = tmp();
    let w = t.path().join("W");
    // Everything fails after the health check: the breaker opens and, with the server not
    // recovering, the run stops with exit 2; finished stages are kept.
    srv.set_rules(vec![Rule::parse("503").unwrap()]);
    let o = pipeline(
        &w,
        "synth/scene_0000/*",
        &srv,
        &[
            "--set",
            "verify.breaker_threshold=3",
            "--set",
            "verify.breaker_wait_s=0.5",
            "--jobs",
            "1",
        ],
    );
    assert_eq!(code(&o), 2, "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("circuit breaker"), "{}", text(&o.stderr));
    assert!(
        w.join("work/synth/scene_0000/pano_00/match/stage.json").exists(),
        "earlier stages are kept"
    );
    srv.set_rules(vec![]);
    let o = pipeline(&w, "synth/scene_0000/*", &srv, &[]);
    assert_eq!(code(&o), 0);
}

#[test]
fn the_api_key_comes_from_the_environment_and_is_never_written() {
    let srv = server();
    let t = tmp();
    let w = t.path().join("W");
    let mut c = curate();
    let cfg = root().join("configs/fixtures.toml");
    c.env("CURATE_VLM_API_KEY", "sk-secret-123").args([
        "run",
        "--input",
        s(&root().join("fixtures/synth")),
        "--out",
        s(&w),
        "--config",
        s(&cfg),
        "--filter",
        "synth/scene_0000/pano_00",
        "--set",
        &format!("verify.base_url={}", srv.base_url()),
    ]);
    let o = run(&mut c);
    assert_eq!(code(&o), 0);
    for (k, v) in tree(&w) {
        assert!(!String::from_utf8_lossy(&v).contains("sk-secret-123"), "the key leaked into {k}");
    }
    assert!(!text(&o.stderr).contains("sk-secret-123"));
}

#[test]
fn the_default_prompt_is_the_papers_character_for_character() {
    let paper = std::fs::read_to_string(fixture("data/paper_prompt.txt")).unwrap();
    assert_eq!(vlm::PAPER_PROMPT, paper);
    let srv = server();
    let t = tmp();
    assert_eq!(code(&pipeline(&t.path().join("W"), "synth/scene_0000/pano_00", &srv, &[])), 0);
    assert!(srv.labels_asked().iter().any(|l| l == "wall"));
}

/// Crops of a real room: `CURATE_KEEP_CROPS=DIR` keeps them for a look.
#[test]
fn crops_of_a_real_room_outline_the_mask_and_show_context() {
    let t = tmp();
    let input = t.path().join("in/room");
    std::fs::create_dir_all(&input).unwrap();
    std::fs::copy(fixture("images/real_indoor_pano_1024x512.png"), input.join("hotel.png"))
        .unwrap();
    let w = t.path().join("W");
    let cfg = root().join("configs/fixtures.toml");
    // The colour stand-in is tuned for the synthetic world; looser filters give it masks of
    // the real room's objects to outline.
    let o = curate_out(&[
        "run",
        "--only",
        "sam3",
        "--input",
        s(input.parent().unwrap()),
        "--out",
        s(&w),
        "--config",
        s(&cfg),
        "--set",
        "sam3.pred_iou_thresh=0.5",
        "--set",
        "sam3.stability_score_thresh=0.8",
    ]);
    assert_eq!(code(&o), 0);
    let masks: Vec<curate::api::MaskRecord> = serde_json::from_slice(
        &std::fs::read(w.join("work/folder/room/hotel/sam3/masks.json")).unwrap(),
    )
    .unwrap();
    let pano = image::open(fixture("images/real_indoor_pano_1024x512.png")).unwrap().into_rgb8();
    let erp = projection::Rgb8::from_raw(1024, 512, pano.into_raw()).unwrap();
    let keep: Option<PathBuf> = std::env::var_os("CURATE_KEEP_CROPS").map(PathBuf::from);
    let mut checked = 0;
    for m in masks.iter().filter(|m| m.area > 2_000 && m.area < 60_000).take(8) {
        let bits = m.decode().unwrap();
        let crop = curate::api::render_crop(&erp, &bits, 0.25, 512);
        let (cw, ch) = (crop.width(), crop.height());
        assert!(cw % 32 == 0 && ch % 32 == 0 && cw.max(ch) <= 512, "{cw}x{ch}");
        let red: Vec<(u32, u32)> = (0..ch)
            .flat_map(|y| (0..cw).map(move |x| (x, y)))
            .filter(|&(x, y)| crop.pixel(x, y) == [255, 0, 0])
            .collect();
        assert!(!red.is_empty(), "mask {} has a contour", m.id);
        // Context: the contour's box leaves a margin on every side the panorama allows.
        let (rx0, rx1) =
            (red.iter().map(|p| p.0).min().unwrap(), red.iter().map(|p| p.0).max().unwrap());
        let (ry0, ry1) =
            (red.iter().map(|p| p.1).min().unwrap(), red.iter().map(|p| p.1).max().unwrap());
        let wraps = m.bbox[2] == 1024;
        if !wraps {
            let touches_top = m.bbox[1] < 20;
            let touches_bottom = m.bbox[1] + m.bbox[3] > 492;
            assert!(rx0 > 0 && rx1 < cw - 1, "mask {}: horizontal context", m.id);
            assert!(touches_top || ry0 > 0, "mask {}: context above", m.id);
            assert!(touches_bottom || ry1 < ch - 1, "mask {}: context below", m.id);
        }
        // The contour is thin: a 2 px band, not a filled blob.
        assert!(red.len() < (cw * ch) as usize / 3, "mask {}: {} red pixels", m.id, red.len());
        if let Some(dir) = &keep {
            std::fs::create_dir_all(dir).unwrap();
            image::RgbImage::from_raw(cw, ch, crop.into_raw())
                .unwrap()
                .save(dir.join(format!("{}.png", m.id)))
                .unwrap();
        }
        checked += 1;
    }
    assert!(checked >= 4, "{checked} masks checked");
}

fn vllm_server(max_model_len: u64, style: testkit::Style) -> TestServer {
    let o = testkit::ServerOptions {
        profile: testkit::Profile::Vllm,
        style,
        max_model_len,
        ..testkit::ServerOptions::default()
    };
    TestServer::start_with(0, "curate-test-vlm", o).unwrap()
}

#[test]
fn a_context_too_small_stops_the_run_before_any_work_or_at_the_first_refusal() {
    let t = tmp();
    // Listed below max_tokens (512) and the question: refused before any work.
    let srv = vllm_server(300, testkit::Style::Instruct);
    let w = t.path().join("W");
    let o = pipeline(&w, "synth/*", &srv, &[]);
    assert_eq!(code(&o), 2, "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(err.contains("max_model_len 300") && err.contains("--max-model-len"), "{err}");
    assert!(!w.join("work").exists(), "nothing ran");
    assert_eq!(srv.chat_requests(), 0);
    // Listed above what the check can rule out, but a crop and the question take more than
    // the 88 tokens left beside max_tokens: vLLM would cut every reply (or refuse the
    // largest prompts), so the first answer stops the run with the reason and the dataset
    // is not walked.
    let srv = vllm_server(600, testkit::Style::Instruct);
    let w = t.path().join("W2");
    let o = pipeline(&w, "synth/*", &srv, &["--jobs", "1", "--set", "verify.concurrency=4"]);
    assert_eq!(code(&o), 2, "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(err.contains("stopped:") && err.contains("--max-model-len"), "{err}");
    assert!(
        err.contains("max_model_len 600") || err.contains("maximum context length is 600"),
        "{err}"
    );
    assert!(srv.context_refusals() + srv.context_cuts() > 0);
    assert!(srv.chat_requests() <= 8, "stopped at the first answers: {}", srv.chat_requests());
    assert!(verdicts(&w).is_empty(), "no item got verdicts of `failed` for it");
}

#[test]
fn the_follow_up_fits_a_context_the_first_request_fitted() {
    let srv = vllm_server(8192, testkit::Style::Instruct);
    let t = tmp();
    // The first requests' prompt sizes, from a run that needs no follow-up.
    let w = t.path().join("W");
    let o = pipeline(&w, "synth/scene_0000/pano_00", &srv, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let v = verdicts(&w);
    assert!(v.iter().all(|r| r["followup"] == false));
    let prompt = v.iter().map(|r| r["usage"]["prompt_tokens"].as_u64().unwrap()).max().unwrap();
    // Now the largest first request fills the context exactly (its prompt and max_tokens
    // 512), and every reply is 500 bytes without a verdict.
    srv.set_max_model_len(prompt + 512);
    srv.set_rules(vec![Rule::parse("ramble:bytes=500").unwrap()]);
    srv.reset_counts();
    let w = t.path().join("W2");
    let o = pipeline(&w, "synth/scene_0000/pano_00", &srv, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    assert_eq!(srv.context_refusals(), 0, "no follow-up overflowed");
    assert_eq!(srv.context_cuts(), 0, "no follow-up was cut short");
    let v = verdicts(&w);
    assert!(!v.is_empty());
    for r in &v {
        assert_eq!(r["followup"], true, "{r}");
        assert!(r["verdict"] == "correct" || r["verdict"] == "incorrect", "{r}");
    }
}

#[test]
fn run_no_verify_needs_no_server_and_exports_the_matched_map() {
    let t = tmp();
    let w = t.path().join("W");
    let cfg = root().join("configs/fixtures.toml");
    let input = root().join("fixtures/synth");
    let o = curate_out(&[
        "run",
        "--input",
        s(&input),
        "--out",
        s(&w),
        "--config",
        s(&cfg),
        "--filter",
        "synth/scene_0000/pano_00",
        "--set",
        "verify.base_url=http://127.0.0.1:9/v1",
        "--no-verify",
    ]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let item = w.join("work/synth/scene_0000/pano_00");
    assert!(item.join("match/stage.json").exists());
    assert!(!item.join("verify").exists(), "the verifier did not run");
    let manifest = std::fs::read_to_string(w.join("labels/manifest.jsonl")).unwrap();
    assert!(manifest.contains("\"label_source\":\"matched\""), "{manifest}");
}

#[test]
fn relabel_asks_the_candidate_classes_and_takes_the_answer_and_eval_counts_it() {
    let srv = server();
    let t = tmp();
    let w = t.path().join("W");
    let sets =
        ["--set", "verify.on_incorrect=\"relabel\"", "--set", "verify.label_unlabelled=true"];
    let o = pipeline(&w, "synth/scene_0000/*", &srv, &sets);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let (asked, constrained) = srv.class_questions();
    assert!(asked > 0, "class questions asked");
    assert_eq!(asked, constrained, "every class question carries the constraint");
    let none = "none of these";
    let (mut relabelled, mut reconfirmed) = (0u64, 0u64);
    let mut class_records = Vec::new();
    for (k, v) in tree(&w.join("work")) {
        let Some(item) =
            k.strip_suffix("verify/verdicts.jsonl").or(k.strip_suffix("verify/labelled.jsonl"))
        else {
            continue;
        };
        let item = w.join("work").join(item);
        for line in String::from_utf8(v).unwrap().lines() {
            let r: serde_json::Value = serde_json::from_str(line).unwrap();
            let answer = if k.ends_with("labelled.jsonl") {
                r.clone()
            } else {
                let Some(a) = r.get("relabel") else {
                    // Only an Incorrect verdict is asked again.
                    continue;
                };
                assert_eq!(r["verdict"], "incorrect", "{r}");
                a.clone()
            };
            class_records.push((item.clone(), r.clone(), answer));
        }
    }
    assert!(!class_records.is_empty());
    for (item, r, a) in &class_records {
        let cands: Vec<&str> =
            a["candidates"].as_array().unwrap().iter().map(|c| c.as_str().unwrap()).collect();
        assert_eq!(cands.last(), Some(&none), "{a}");
        // An Incorrect verdict's question offers the label itself first (a second check).
        let own = r["label"].as_str();
        if let Some(l) = own {
            assert_eq!(cands.first(), Some(&l), "the own label is offered first: {r}");
        }
        let crop = rgb(&item.join(r["crop"].as_str().unwrap()));
        let j = testkit::judge(crop.as_raw(), crop.width() as usize, crop.height() as usize);
        let want = j.class.filter(|c| cands.contains(c)).unwrap_or(none);
        assert_eq!(a["chosen"], want, "the judge's class when offered, else none: {r}");
        let took = want != none;
        assert_eq!(a["label_id"].is_u64(), took, "{a}");
        if r.get("verdict").is_some() {
            assert_eq!(r["removed"], !took, "{r}");
        }
        if own == Some(want) {
            assert_eq!(a["label_id"], r["label_id"], "kept under its own label: {r}");
            reconfirmed += 1;
        } else {
            relabelled += u64::from(took);
        }
    }
    assert!(relabelled > 0, "some masks took another class");
    let o = curate_out(&[
        "eval",
        "--out",
        s(&w),
        "--gt",
        s(&fixture("synth")),
        "--dataset",
        "synth",
        "--json",
    ]);
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let ver = &e["verifier"];
    let counted =
        ver["relabelled_right"].as_u64().unwrap() + ver["relabelled_wrong"].as_u64().unwrap();
    assert_eq!(counted, relabelled, "{ver}");
    assert_eq!(ver["reconfirmed"].as_u64().unwrap(), reconfirmed, "{ver}");
    assert!(ver["recovered"].as_u64().unwrap() <= ver["relabelled_right"].as_u64().unwrap());
    // A rerun of the stage takes every class answer from the cache.
    let before = srv.class_questions().0;
    let o = pipeline(&w, "synth/scene_0000/*", &srv, &[&sets[..], &["--from", "verify"]].concat());
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    assert_eq!(srv.class_questions().0, before, "no class question asked again");
}

/// A judge that calls every right label Incorrect (and every wrong one Correct) loses every
/// right mask under `remove`; under `relabel` the class question, which offers the own label,
/// keeps them: the verified map is the matched one.
#[test]
fn relabel_undoes_a_judge_that_errs_on_right_labels() {
    let opts = testkit::ServerOptions {
        error_rate_right: Some(1.0),
        error_rate_wrong: Some(1.0),
        ..Default::default()
    };
    let srv = TestServer::start_with(0, "curate-test-vlm", opts).unwrap();
    let t = tmp();
    let item_rel = "work/synth/scene_0000/pano_00";
    let mut maps = Vec::new();
    for mode in ["remove", "relabel"] {
        let w = t.path().join(mode);
        let set = format!("verify.on_incorrect=\"{mode}\"");
        let o = pipeline(&w, "synth/scene_0000/pano_00", &srv, &["--set", &set]);
        assert_eq!(code(&o), 0, "{}", text(&o.stderr));
        let item = w.join(item_rel);
        let v = verdicts(&w);
        let right: Vec<&serde_json::Value> = v
            .iter()
            .filter(|r| {
                let crop = rgb(&item.join(r["crop"].as_str().unwrap()));
                let j =
                    testkit::judge(crop.as_raw(), crop.width() as usize, crop.height() as usize);
                j.class == r["label"].as_str()
            })
            .collect();
        assert!(!right.is_empty());
        for r in &right {
            assert_eq!(r["verdict"], "incorrect", "{r}");
            assert_eq!(r["removed"], mode == "remove", "{r}");
        }
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(item.join("verify/summary.json")).unwrap())
                .unwrap();
        if mode == "relabel" {
            assert_eq!(summary["reconfirmed"].as_u64(), Some(right.len() as u64), "{summary}");
            assert!(summary.get("relabelled").is_none(), "{summary}");
        }
        let read = |p: &str| std::fs::read(item.join(p)).unwrap();
        maps.push((read("match/semantic_matched.png"), read("verify/semantic_verified.png")));
    }
    assert_ne!(maps[0].0, maps[0].1, "remove drops the right masks");
    assert_eq!(maps[1].0, maps[1].1, "relabel keeps them: verified = matched");
}

#[test]
fn an_erring_judge_errs_both_ways() {
    let opts = testkit::ServerOptions { error_rate: 1.0, error_seed: 3, ..Default::default() };
    let srv = TestServer::start_with(0, "curate-test-vlm", opts).unwrap();
    let t = tmp();
    let w = t.path().join("W");
    let o = pipeline(&w, "synth/scene_0000/pano_00", &srv, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let item = w.join("work/synth/scene_0000/pano_00");
    let v = verdicts(&w);
    let (mut flipped_right, mut flipped_wrong) = (0, 0);
    for r in &v {
        let crop = rgb(&item.join(r["crop"].as_str().unwrap()));
        let j = testkit::judge(crop.as_raw(), crop.width() as usize, crop.height() as usize);
        let right = j.class == r["label"].as_str();
        assert_eq!(r["verdict"], if right { "incorrect" } else { "correct" }, "{r}");
        if right { flipped_right += 1 } else { flipped_wrong += 1 }
    }
    assert!(flipped_right > 0 && flipped_wrong > 0, "{flipped_right} right, {flipped_wrong} wrong");
}
