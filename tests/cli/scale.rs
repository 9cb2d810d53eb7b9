//! Scale-out: shards that add up to one run, refusals of a second process on a shard,
//! several VLM endpoints.

use std::path::Path;
use std::time::Duration;

use crate::util::*;
use testkit::{Rule, TestServer};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn args(w: &Path, url: &str, extra: &[&str]) -> Vec<String> {
    let cfg = root().join("configs/fixtures.toml");
    let input = root().join("fixtures/synth");
    let mut a: Vec<String> =
        ["run", "--input", s(&input), "--out", s(w), "--config", s(&cfg), "--quiet"]
            .iter()
            .map(|x| x.to_string())
            .collect();
    a.push("--set".into());
    a.push(format!("verify.base_url={url}"));
    a.extend(extra.iter().map(|x| x.to_string()));
    a
}

#[test]
fn three_shards_in_any_order_one_killed_and_restarted_give_the_labels_of_one_run() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let url = srv.base_url();
    let t = tmp();
    let single = t.path().join("single");
    assert_eq!(code(&run(curate().args(args(&single, &url, &[])))), 0);

    let w = t.path().join("sharded");
    // Shard 2 first, then shard 0 killed partway and restarted, then shard 1.
    assert_eq!(code(&run(curate().args(args(&w, &url, &["--shard", "2/3"])))), 0);
    let mut child =
        curate().args(args(&w, &url, &["--shard", "0/3", "--jobs", "1"])).spawn().unwrap();
    let started = std::time::Instant::now();
    while tree(&w.join("work")).keys().filter(|k| k.ends_with("sam3/stage.json")).count() < 2
        && started.elapsed().as_secs() < 120
    {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    assert!(!child.wait().unwrap().success());
    assert!(w.join("locks/shard-0-of-3.lock").exists(), "the killed process left its lock");
    assert_eq!(
        code(&run(curate().args(args(&w, &url, &["--shard", "0/3"])))),
        0,
        "the stale lock is taken over"
    );
    let o = run(curate()
        .env("SLURM_ARRAY_TASK_ID", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "3")
        .args(args(&w, &url, &[])));
    assert_eq!(code(&o), 0, "shard 1 from the Slurm variables");

    let (a, b) = (tree(&single.join("labels")), tree(&w.join("labels")));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(b[k] == *v, "labels/{k} differs between the sharded and the single run");
    }
    // Status and audit see the whole work directory.
    let st: serde_json::Value =
        serde_json::from_slice(&curate_out(&["status", "--out", s(&w), "--json"]).stdout).unwrap();
    assert_eq!(st["stages"]["export"]["done"], 6);
    let audit: serde_json::Value =
        serde_json::from_slice(&curate_out(&["audit", "--out", s(&w), "--json"]).stdout).unwrap();
    assert_eq!(audit["verified_items"], 6);
    let runs: Vec<_> = tree(&w.join("runs")).into_keys().collect();
    for i in 0..3 {
        assert!(
            runs.iter().any(|r| r.contains(&format!("shard-{i}-of-3"))),
            "a run record per shard: {runs:?}"
        );
    }
    assert!(!w.join("locks/shard-0-of-3.lock").exists(), "locks are released");
}

#[test]
fn a_second_process_on_the_same_shard_is_refused() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    srv.set_latency_ms(300);
    let url = srv.base_url();
    let t = tmp();
    let w = t.path().join("W");
    let mut first =
        curate().args(args(&w, &url, &["--filter", "synth/scene_0000/*"])).spawn().unwrap();
    let started = std::time::Instant::now();
    while !w.join("locks/shard-0-of-1.lock").exists() && started.elapsed().as_secs() < 60 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let o = run(curate().args(args(&w, &url, &["--filter", "synth/scene_0000/*"])));
    assert_eq!(code(&o), 1);
    assert!(text(&o.stderr).contains("already being processed by pid"), "{}", text(&o.stderr));
    // Another shard count at the same time would process items twice: refused too.
    let o = run(curate().args(args(&w, &url, &["--shard", "0/2"])));
    assert_eq!(code(&o), 1);
    assert!(text(&o.stderr).contains("process items twice"), "{}", text(&o.stderr));
    assert!(first.wait().unwrap().success(), "the first run is unharmed");
}

#[test]
fn requests_spread_over_several_endpoints_and_a_failing_one_is_taken_out() {
    let good = TestServer::start(0, "curate-test-vlm").unwrap();
    let bad = TestServer::start(0, "curate-test-vlm").unwrap();
    bad.set_rules(vec![Rule::parse("503").unwrap()]);
    let t = tmp();
    let w = t.path().join("W");
    let urls = format!("[\"{}\", \"{}\"]", bad.base_url(), good.base_url());
    let o = run(curate().args(args(
        &w,
        &urls,
        &["--filter", "synth/scene_0000/pano_00", "--set", "verify.backoff_base_s=0.01"],
    )));
    assert_eq!(code(&o), 0);
    let verdicts =
        std::fs::read_to_string(w.join("work/synth/scene_0000/pano_00/verify/verdicts.jsonl"))
            .unwrap();
    assert!(
        verdicts
            .lines()
            .all(|l| l.contains("\"verdict\":\"correct\"")
                || l.contains("\"verdict\":\"incorrect\""))
    );
    assert!(good.chat_requests() > 0 && bad.chat_requests() > 0, "both were tried");
    // The first wave is spread round-robin (about half lands on the failing server); after
    // its failures it is taken out, so it sees no retries beyond that wave.
    let masks = verdicts.lines().count() as u64;
    assert!(
        bad.chat_requests() <= masks / 2 + 3,
        "{} requests reached the failing endpoint for {masks} masks",
        bad.chat_requests()
    );
    assert!(good.chat_requests() >= masks, "every mask was answered by the good one");
}

#[test]
fn a_failing_endpoint_is_retried_after_its_cooldown() {
    let good = TestServer::start(0, "curate-test-vlm").unwrap();
    let flaky = TestServer::start(0, "curate-test-vlm").unwrap();
    // Down for its first three requests, then healthy.
    flaky.set_rules(vec![Rule::parse("503:first=3").unwrap()]);
    for s in [&good, &flaky] {
        s.set_latency_ms(60);
    }
    let t = tmp();
    let w = t.path().join("W");
    let urls = format!("[\"{}\", \"{}\"]", flaky.base_url(), good.base_url());
    let o = run(curate().args(args(
        &w,
        &urls,
        &[
            "--filter",
            "synth/scene_0000/pano_00",
            "--set",
            "verify.backoff_base_s=0.01",
            "--set",
            "verify.concurrency=2",
            "--set",
            "verify.endpoint_cooldown_s=0.2",
        ],
    )));
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    // Three failures take it out; with 2 requests in flight of 60 ms each the item's
    // questions last well past the 0.2 s cooldown, so it must be asked again.
    assert!(
        flaky.chat_requests() > 3,
        "the endpoint was not tried again after its cooldown ({} requests)",
        flaky.chat_requests()
    );
}

#[test]
fn a_finished_rerun_loads_no_model_and_contacts_no_server() {
    let t = tmp();
    let w = t.path().join("w");
    let only = ["--filter", "synth/scene_0000/*"];
    let url = {
        let srv = TestServer::start(0, "curate-test-vlm").unwrap();
        let url = srv.base_url();
        assert_eq!(code(&run(curate().args(args(&w, &url, &only)))), 0);
        url
    }; // the server is gone from here on
    let before = artifacts(&w.join("work"));
    // No ONNX Runtime either: nothing may load it when nothing is left to do.
    let dead_runtime = ["--set", "runtime.onnxruntime=/nonexistent/libonnxruntime.so"];
    let o = run(curate().env_remove("ORT_DYLIB_PATH").args(args(
        &w,
        &url,
        &[&only[..], &dead_runtime[..]].concat(),
    )));
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let runs: Vec<_> = tree(&w.join("runs")).into_keys().collect();
    let last = json(&w.join("runs").join(runs.last().unwrap()));
    assert_eq!(last["already_done"], 2);
    for stage in ["project", "sam3", "panst3r", "match", "verify", "export"] {
        assert_eq!(last["totals"][stage]["skipped"], 2, "{stage}");
        assert_eq!(last["totals"][stage]["ran"], 0, "{stage}");
    }
    assert_eq!(json(&w.join("labels/classes.json")).as_array().map(Vec::len), Some(100));
    assert_eq!(
        std::fs::read_to_string(w.join("labels/manifest.jsonl")).unwrap().lines().count(),
        2
    );

    // Work for the verifier with its server down: refused before anything runs (a closed
    // port is waited for, as a server still loading keeps it closed: not for long here).
    let down = ["--from", "verify", "--set", "verify.ready_timeout_s=1"];
    let o = run(curate().args(args(&w, &url, &[&only[..], &down[..]].concat())));
    assert_eq!(code(&o), 2, "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("unreachable"), "{}", text(&o.stderr));
    assert_eq!(artifacts(&w.join("work")), before, "nothing was touched");
}
