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
