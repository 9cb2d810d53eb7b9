//! Nothing lost when a rerun fails, no two writers (issue 20): a forced rerun keeps the
//! previous result until its new one is complete, a lock that cannot be read is never taken
//! over, `review apply` writes under the lock and only onto the masks it was made for.

use std::path::Path;

use crate::util::*;
use testkit::{Rule, TestServer};

/// The fixtures' first scene (two panoramas), every stage, the verifier on a test server.
fn full_run(w: &Path, srv: &TestServer) -> Curate {
    Curate::fixtures_run(&fixture("synth"), w)
        .arg("--filter")
        .arg("synth/scene_0000/*")
        .vlm(&srv.base_url())
        .set("verify.retries=0")
        .set("verify.breaker_threshold=2")
        .set("verify.breaker_wait_s=0.2")
}

/// `labels/` as a loader sees it: a killed writer's hidden temporary (`.name.pid.tmp`,
/// removed by the next run) is not a label.
fn visible_labels(w: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    tree(&w.join("labels"))
        .into_iter()
        .filter(|(k, _)| {
            let name = Path::new(k).file_name().unwrap().to_string_lossy().into_owned();
            !(name.starts_with('.') && name.ends_with(".tmp"))
        })
        .collect()
}

fn records(w: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    tree(&w.join("work")).into_iter().filter(|(k, _)| k.ends_with("stage.json")).collect()
}

#[test]
fn a_failed_forced_rerun_keeps_the_previous_labels_stage_results_and_manifest() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let w = t.path().join("W");
    full_run(&w, &srv).expect(0);
    let labels = tree(&w.join("labels"));
    assert_eq!(labels.len(), 4, "two label maps, classes.json, manifest.jsonl");
    let verify: std::collections::BTreeMap<_, _> =
        artifacts(&w).into_iter().filter(|(k, _)| k.contains("/verify/")).collect();
    let before = records(&w);
    srv.set_rules(vec![Rule::parse("500").unwrap()]);
    for how in [&["--from", "verify"][..], &["--force"][..]] {
        // Without its verdict cache (removed, or the work directory moved) the rerun asks.
        for item in ["pano_00", "pano_01"] {
            let cache = w.join("work/synth/scene_0000").join(item).join("verify-cache.jsonl");
            let _ = std::fs::remove_file(cache); // a failed run may have answered none
        }
        let o = full_run(&w, &srv).args(how).output();
        assert_ne!(o.code(), 0, "{how:?}: a failing server is a failed run: {}", o.stderr());
        let err = o.stderr();
        assert!(err.contains("previous result is kept"), "{how:?} says so:\n{err}");
        assert_eq!(tree(&w.join("labels")), labels, "{how:?}: labels/ exactly as it was");
        let now: std::collections::BTreeMap<_, _> =
            artifacts(&w).into_iter().filter(|(k, _)| k.contains("/verify/")).collect();
        assert_eq!(now, verify, "{how:?}: the previous verify artifacts are kept");
        for (k, v) in &before {
            if k.contains("/verify/") {
                assert_eq!(records(&w)[k], *v, "{how:?}: {k} is the previous record");
            }
        }
        let st = Curate::new("status").out(&w).arg("--json").expect(0).json();
        assert_eq!(st["stages"]["verify"]["done"], 2, "{how:?}: {st}");
        assert_eq!(st["stages"]["export"]["done"], 2, "{how:?}: {st}");
        assert!(!tree(&w).keys().any(|k| k.contains(".staging")), "no staging directory left");
    }
    // The server back: the forced rerun completes and gives the same labels.
    srv.set_rules(vec![]);
    full_run(&w, &srv).arg("--from").arg("verify").expect(0);
    assert_eq!(tree(&w.join("labels")), labels);
}

/// kill -9 at random moments of forced reruns (`--from verify`, `--force`) against a server
/// that answers 500 or never answers: after every kill, and after a last failing rerun to
/// its end, `labels/` is byte for byte what the complete run wrote. `CURATE_CRASH_KILLS`
/// sets how many kills (CI: 3).
#[test]
fn kill_9_during_forced_reruns_against_a_failing_server_never_loses_a_label() {
    let kills = crash_kills(3);
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let w = t.path().join("W");
    let started = std::time::Instant::now();
    full_run(&w, &srv).expect(0);
    let full = started.elapsed();
    let labels = tree(&w.join("labels"));
    assert_eq!(labels.len(), 4, "two label maps, classes.json, manifest.jsonl");
    let forget_answers = || {
        for item in ["pano_00", "pano_01"] {
            let cache = w.join("work/synth/scene_0000").join(item).join("verify-cache.jsonl");
            let _ = std::fs::remove_file(cache); // a killed run may have answered none
        }
    };
    for (i, at) in kill_moments(0x2545_f491_4f6c_dd1d, full, kills).into_iter().enumerate() {
        let fault = if i % 2 == 0 { "500" } else { "hang" };
        let how: &[&str] = if i % 3 == 2 { &["--force"] } else { &["--from", "verify"] };
        srv.set_rules(vec![Rule::parse(fault).unwrap()]);
        forget_answers();
        let mut child = full_run(&w, &srv).args(how).arg("--quiet").spawn();
        std::thread::sleep(at);
        let _ = child.kill(); // SIGKILL, or it had already finished
        let _ = child.wait();
        assert_eq!(
            visible_labels(&w),
            labels,
            "kill {i} ({fault}, {how:?}, at {at:?} of a {full:?} run): labels/ as the complete run wrote it"
        );
    }
    srv.set_rules(vec![Rule::parse("500").unwrap()]);
    forget_answers();
    let o = full_run(&w, &srv).arg("--from").arg("verify").output();
    // 3: the items failed; 2: the verifier's breaker stopped the run.
    assert!([2, 3].contains(&o.code()), "a failing server is a failed run: {}", o.stderr());
    assert!(o.stderr().contains("previous result is kept"), "{}", o.stderr());
    assert_eq!(tree(&w.join("labels")), labels, "labels/ exactly, no temporary file left");
}

#[test]
fn a_lock_that_cannot_be_read_is_never_taken_over() {
    let t = tmp();
    let w = t.path().join("W");
    let lock = w.join("locks/shard-0-of-1.lock");
    std::fs::create_dir_all(lock.parent().unwrap()).unwrap();
    for junk in [&b""[..], b"{\"index\":0,\"cou"] {
        std::fs::write(&lock, junk).unwrap();
        let o = Curate::fixtures_run(&fixture("synth"), &w).only("project").expect(1);
        let err = o.stderr();
        assert!(err.contains("cannot be read") && err.contains("remove"), "{err}");
        assert_eq!(std::fs::read(&lock).unwrap(), junk, "the lock is left as it was");
        assert!(!w.join("work").exists(), "no work was done: {err}");
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap().trim().to_string()
}

/// A lock file naming this test process (alive) as its holder.
fn held_lock(path: &Path, index: u32, count: u32) {
    let info = serde_json::json!({
        "index": index, "count": count, "pid": std::process::id(), "start_ticks": 0,
        "host": hostname(), "since": "now"
    });
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, info.to_string()).unwrap();
}

#[test]
fn review_apply_takes_the_lock_and_decides_only_on_the_masks_of_its_report() {
    let t = tmp();
    let w = t.path().join("W");
    Curate::fixtures_run(&fixture("synth"), &w)
        .arg("--filter")
        .arg("synth/scene_0000/pano_00")
        .expect(0);
    Curate::new("audit").out(&w).expect(0);
    let item = w.join("work/synth/scene_0000/pano_00");
    let fp = json(&item.join("sam3/stage.json"))["fingerprint"].as_str().unwrap().to_string();
    let mask = json(&item.join("sam3/masks.json"))[0]["id"].as_u64().unwrap();
    let page = std::fs::read_to_string(w.join("audit/pano/synth__scene_0000__pano_00.html"))
        .unwrap_or_default()
        + &tree(&w.join("audit/lists"))
            .values()
            .map(|b| String::from_utf8_lossy(b).into_owned())
            .collect::<String>();
    assert!(page.contains(&format!("data-masks=\"{fp}\"")), "the report names the masks");
    let file = t.path().join("decisions.json");
    let write = |work: &Path, masks: &str| {
        let d = serde_json::json!({
            "format": "curate-decisions/1", "work": work,
            "decisions": [{"item": "synth/scene_0000/pano_00", "mask": mask, "masks": masks,
                           "action": "remove"}]
        });
        std::fs::write(&file, d.to_string()).unwrap();
    };
    let apply = || Curate::new("review").arg("apply").arg(&file).out(&w);
    // Masks of another sam3 result (a `--from sam3` run since, another setting).
    write(&w, "0123456789abcdef0123456789abcdef");
    let o = apply().expect(1);
    assert!(o.stderr().contains("changed since the report"), "{}", o.stderr());
    // Saved from another work directory.
    write(t.path(), &fp);
    let o = apply().expect(1);
    assert!(o.stderr().contains("belong to one work directory"), "{}", o.stderr());
    // A run holds the work directory: refused, nothing written.
    write(&w, &fp);
    let lock = w.join("locks/shard-0-of-1.lock");
    held_lock(&lock, 0, 1);
    let o = apply().expect(1);
    assert!(o.stderr().contains("is being processed by a run"), "{}", o.stderr());
    assert!(!w.join("overrides.jsonl").exists());
    std::fs::remove_file(&lock).unwrap();
    // While a review holds it, a run is refused.
    held_lock(&w.join("locks/review.lock"), 0, 0);
    let o = Curate::fixtures_run(&fixture("synth"), &w).only("project").expect(1);
    assert!(o.stderr().contains("review apply"), "{}", o.stderr());
    std::fs::remove_file(w.join("locks/review.lock")).unwrap();
    // The right masks, nothing running: applied, the lock released.
    apply().expect(0);
    assert!(w.join("overrides.jsonl").exists());
    assert!(tree(&w.join("locks")).is_empty(), "{:?}", tree(&w.join("locks")).keys());
}
