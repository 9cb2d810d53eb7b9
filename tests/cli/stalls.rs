//! Stalls and signals (issue 20): a dead endpoint among several does not hold up the start,
//! a signal stops every stage from taking new work and the exit says what happened.

use std::time::{Duration, Instant};

use crate::util::*;
use testkit::TestServer;

#[test]
fn a_dead_endpoint_in_the_list_does_not_stall_the_start() {
    let good = TestServer::start(0, "curate-test-vlm").unwrap();
    // A port nothing listens on (a node that died, or never came up).
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
    let urls = format!("[\"http://{dead}/v1\", \"{}\"]", good.base_url());
    let t = tmp();
    let w = t.path().join("W");
    let started = Instant::now();
    let o = Curate::fixtures_run(&fixture("synth"), &w)
        .arg("--filter")
        .arg("synth/scene_0000/pano_00")
        .set("verify.enabled=true")
        .set(&format!("verify.base_url={urls}"))
        .set("verify.ready_timeout_s=120")
        .expect(0);
    let took = started.elapsed();
    assert!(took < Duration::from_secs(60), "started on the live endpoint at once ({took:?})");
    assert!(o.stderr().contains(&format!("{dead}/v1 is not ready")), "{}", o.stderr());
}

/// Waits up to `limit` for `path` to exist.
fn wait_file(path: &std::path::Path, limit: Duration) {
    let started = Instant::now();
    while !path.exists() {
        assert!(started.elapsed() < limit, "{} never appeared", path.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits up to `limit` for the child to end; kills it and fails the test otherwise.
fn ends_within(mut child: std::process::Child, limit: Duration) -> std::process::Output {
    let started = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if started.elapsed() > limit {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("still running after {limit:?}:\n{}", text(&o.stderr));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn sigterm_cuts_an_open_breakers_wait_short_and_stops_every_stage() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    srv.set_rules(vec![testkit::Rule::parse("500").unwrap()]);
    let t = tmp();
    let w = t.path().join("W");
    let child = Curate::fixtures_run(&fixture("synth"), &w)
        .vlm(&srv.base_url())
        .set("verify.retries=0")
        .set("verify.breaker_threshold=1")
        .set("verify.breaker_wait_s=600")
        .spawn();
    // The first item reaches verify, whose breaker opens and waits.
    wait_file(&w.join("work/synth/scene_0000/pano_00/match/stage.json"), Duration::from_secs(120));
    std::thread::sleep(Duration::from_millis(1500));
    let sent = Instant::now();
    signal(&child, 15);
    let o = ends_within(child, Duration::from_secs(30));
    let err = text(&o.stderr);
    assert!(sent.elapsed() < Duration::from_secs(30), "within Slurm's 30 s grace");
    assert_eq!(code(&o), 143, "items were cut short: {err}");
    assert!(err.contains("stopped by SIGTERM"), "{err}");
    assert!(tree(&w.join("locks")).is_empty(), "the lock is released");
    assert!(w.join("runs").is_dir(), "the run record is written");
    let done = tree(&w.join("work")).keys().filter(|k| k.ends_with("export/stage.json")).count();
    assert_eq!(done, 0, "no item went on to export after the signal: {err}");
}

#[test]
fn a_second_ctrl_c_during_model_inference_prints_no_raw_runtime_error() {
    let t = tmp();
    let input = fixture_copies(t.path(), 12);
    let w = t.path().join("W");
    let child = Curate::fixtures_run(&input, &w).spawn();
    wait_file(&w.join("work/folder/s0/p000/project/stage.json"), Duration::from_secs(120));
    std::thread::sleep(Duration::from_millis(300));
    signal(&child, 2);
    std::thread::sleep(Duration::from_millis(100));
    signal(&child, 2);
    let o = ends_within(child, Duration::from_secs(30));
    let err = text(&o.stderr);
    assert_eq!(code(&o), 130, "{err}");
    assert!(!err.contains('\u{1b}'), "no colour codes: {err:?}");
    assert!(!err.to_lowercase().contains("onnxruntime"), "no runtime error text: {err}");
}

#[test]
fn sigterm_after_every_item_finished_exits_by_what_happened() {
    let t = tmp();
    let w = t.path().join("W");
    let one = || {
        Curate::fixtures_run(&fixture("synth"), &w)
            .arg("--filter")
            .arg("synth/scene_0000/pano_00")
            .set("sam3.points_per_side=8")
            .set("sam3.points_per_side_y=4")
    };
    one().only("project").expect(0);
    // Another process holds the manifest: the run finishes every item, then waits for it
    // to write `labels/manifest.jsonl` — the signal lands in that final step.
    let held = w.join("locks/manifest.lock");
    std::fs::write(&held, "1 elsewhere").unwrap();
    let child = one().spawn();
    wait_file(&w.join("work/synth/scene_0000/pano_00/export/stage.json"), Duration::from_secs(120));
    std::thread::sleep(Duration::from_millis(500));
    signal(&child, 15);
    std::thread::sleep(Duration::from_millis(300));
    std::fs::remove_file(&held).unwrap();
    let o = ends_within(child, Duration::from_secs(60));
    let err = text(&o.stderr);
    assert_eq!(code(&o), 0, "nothing was cut short: {err}");
    assert!(err.contains("SIGTERM received after every item had finished"), "{err}");
    let manifest = std::fs::read_to_string(w.join("labels/manifest.jsonl")).unwrap();
    assert_eq!(manifest.lines().count(), 1, "the manifest is written: {manifest}");
    assert!(tree(&w.join("locks")).is_empty(), "the locks are released");
}
