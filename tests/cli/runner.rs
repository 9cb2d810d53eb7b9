//! The runner's promises: reruns rewrite nothing, config changes rerun what depends on
//! them, a killed run resumes to identical artifacts, bad inputs fail alone.

use std::path::Path;
use std::time::Duration;

use crate::util::*;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_second_run_rewrites_nothing() {
    let t = tmp();
    let w = t.path().join("W");
    let input = fixture("synth");
    assert_eq!(
        code(&curate_out(&["run", "--only", "project", "--input", s(&input), "--out", s(&w)])),
        0
    );
    let before = mtimes(&w);
    let bytes = tree(&w);
    std::thread::sleep(Duration::from_millis(20));
    let o = curate_out(&["run", "--only", "project", "--input", s(&input), "--out", s(&w)]);
    assert_eq!(code(&o), 0);
    assert!(text(&o.stderr).contains("ran     0  fresh     6"), "{}", text(&o.stderr));
    let after = mtimes(&w);
    for (k, t0) in &before {
        assert_eq!(after.get(k), Some(t0), "{k} was rewritten");
    }
    let new: Vec<_> = after.keys().filter(|k| !before.contains_key(*k)).collect();
    assert_eq!(new.len(), 1, "only a new run record: {new:?}");
    assert!(new[0].starts_with("runs/"));
    let bytes_after = tree(&w);
    for (k, v) in &bytes {
        assert_eq!(bytes_after.get(k), Some(v), "{k} changed");
    }
}

#[test]
fn changing_the_overlap_reruns_project_and_reports_it() {
    let t = tmp();
    let w = t.path().join("W");
    let input = fixture("synth");
    assert_eq!(
        code(&curate_out(&["run", "--only", "project", "--input", s(&input), "--out", s(&w)])),
        0
    );
    let cams = w.join("work/synth/scene_0000/pano_00/project/cameras.json");
    let f0 = json(&cams)["crops"][0]["fx"].as_f64().unwrap();
    let o = curate_out(&[
        "run",
        "--only",
        "project",
        "--input",
        s(&input),
        "--out",
        s(&w),
        "--set",
        "projection.overlap_h=82",
    ]);
    assert_eq!(code(&o), 0);
    assert!(text(&o.stderr).contains("project  ran     6"), "{}", text(&o.stderr));
    let f1 = json(&cams)["crops"][0]["fx"].as_f64().unwrap();
    assert!(f1 > f0, "less overlap means a longer focal length: {f0} → {f1}");
    // Status judged against the latest run's config: all fresh.
    let o = curate_out(&["status", "--out", s(&w), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["stages"]["project"]["done"], 6);
    // Against the default config, everything is stale.
    let o = curate_out(&["status", "--out", s(&w), "--json", "--set", "projection.overlap_h=85"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["stages"]["project"]["stale"], 6);
}

#[test]
fn kill_9_mid_run_then_rerun_gives_byte_identical_artifacts() {
    let t = tmp();
    let input = fixture_copies(t.path(), 30);
    let clean = t.path().join("clean");
    assert_eq!(
        code(&curate_out(&[
            "run",
            "--only",
            "project",
            "--input",
            s(&input),
            "--out",
            s(&clean),
            "--jobs",
            "2"
        ])),
        0
    );

    let w = t.path().join("W");
    let mut child = curate()
        .args([
            "run",
            "--only",
            "project",
            "--input",
            s(&input),
            "--out",
            s(&w),
            "--jobs",
            "1",
            "--quiet",
        ])
        .spawn()
        .unwrap();
    // Kill as soon as the first item is finished, while later ones are being written.
    let started = std::time::Instant::now();
    loop {
        let done =
            tree(&w.join("work")).keys().filter(|k| k.ends_with("project/stage.json")).count();
        if done >= 1 || started.elapsed() > Duration::from_secs(60) {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    assert!(!status.success(), "the run was killed before finishing");
    let partial =
        tree(&w.join("work")).keys().filter(|k| k.ends_with("project/stage.json")).count();
    assert!(partial < 30, "killed mid-run ({partial} items done)");

    let o = curate_out(&[
        "run",
        "--only",
        "project",
        "--input",
        s(&input),
        "--out",
        s(&w),
        "--jobs",
        "2",
    ]);
    assert_eq!(code(&o), 0);
    let a = artifacts(&clean);
    let b = artifacts(&w);
    let only_a: Vec<_> = a.keys().filter(|k| !b.contains_key(*k)).collect();
    let only_b: Vec<_> = b.keys().filter(|k| !a.contains_key(*k)).collect();
    assert!(
        only_a.is_empty() && only_b.is_empty(),
        "only in the clean run: {only_a:?}; only after resume: {only_b:?}"
    );
    for (k, v) in &a {
        assert!(b[k] == *v, "{k} differs after resume");
    }
    assert!(!b.keys().any(|k| k.ends_with(".tmp")), "no temporaries left");
}

#[test]
fn one_corrupt_jpeg_fails_alone_and_a_fixed_file_finishes_on_rerun() {
    let t = tmp();
    let input = fixture_copies(t.path(), 4);
    let bad = input.join("s1/p001.jpg");
    let good = std::fs::read(&bad).unwrap();
    std::fs::write(&bad, &good[..good.len() / 2]).unwrap();
    let w = t.path().join("W");
    let o = curate_out(&["run", "--only", "project", "--input", s(&input), "--out", s(&w)]);
    assert_eq!(code(&o), 3, "some items failed");
    let err = text(&o.stderr);
    assert!(err.contains("p001.jpg") && err.contains("1 item(s) failed"), "{err}");
    for i in [0, 2, 3] {
        let rec = json(&w.join(format!("work/folder/s{}/p{i:03}/project/stage.json", i % 3)));
        assert_eq!(rec["status"], "done");
    }
    let o = curate_out(&["status", "--out", s(&w)]);
    assert_eq!(code(&o), 3);
    assert!(
        text(&o.stdout).contains("folder/s1/p001 [project]")
            && text(&o.stdout).contains("p001.jpg"),
        "{}",
        text(&o.stdout)
    );

    std::fs::write(&bad, &good).unwrap();
    let o = curate_out(&["run", "--only", "project", "--input", s(&input), "--out", s(&w)]);
    assert_eq!(code(&o), 0);
    assert!(text(&o.stderr).contains("project  ran     1  fresh     3"), "{}", text(&o.stderr));
    assert_eq!(code(&curate_out(&["status", "--out", s(&w)])), 0);
}

#[test]
fn filter_limit_and_shard_select_items_stably() {
    let t = tmp();
    let input = fixture("synth");
    let w = t.path().join("W");
    let o = curate_out(&[
        "run",
        "--only",
        "project",
        "--input",
        s(&input),
        "--out",
        s(&w),
        "--filter",
        "synth/scene_0001/*",
    ]);
    assert_eq!(code(&o), 0);
    let items: Vec<_> = tree(&w.join("work"))
        .keys()
        .filter(|k| k.ends_with("project/stage.json"))
        .cloned()
        .collect();
    assert_eq!(items.len(), 2);
    assert!(items.iter().all(|k| k.contains("scene_0001")));

    let w2 = t.path().join("W2");
    assert_eq!(
        code(&curate_out(&[
            "run",
            "--only",
            "project",
            "--input",
            s(&input),
            "--out",
            s(&w2),
            "--limit",
            "1"
        ])),
        0
    );
    assert_eq!(
        tree(&w2.join("work")).keys().filter(|k| k.ends_with("project/stage.json")).count(),
        1
    );

    // Shards partition the items, whatever the order they run in.
    let mut seen = std::collections::BTreeSet::new();
    for i in 0..3 {
        let wi = t.path().join(format!("shard{i}"));
        let shard = format!("{i}/3");
        let o = curate_out(&[
            "run",
            "--only",
            "project",
            "--input",
            s(&input),
            "--out",
            s(&wi),
            "--shard",
            &shard,
        ]);
        assert_eq!(code(&o), 0, "an empty shard is not an error either");
        for k in tree(&wi.join("work")).keys().filter(|k| k.ends_with("project/stage.json")) {
            assert!(seen.insert(k.clone()), "{k} in two shards");
        }
    }
    assert_eq!(seen.len(), 6);
}

#[test]
fn usage_and_config_errors_exit_1_and_name_the_problem() {
    let t = tmp();
    let w = t.path().join("W");
    let input = fixture("synth");
    let o =
        curate_out(&["run", "--input", s(&input), "--out", s(&w), "--set", "projection.veiws=4"]);
    assert_eq!(code(&o), 1);
    assert!(text(&o.stderr).contains("projection.veiws"));
    let o = curate_out(&[
        "run",
        "--only",
        "project",
        "--input",
        s(&input),
        "--out",
        s(&w),
        "--set",
        "match.iou_threshold=2",
    ]);
    assert_eq!(code(&o), 1);
    assert!(text(&o.stderr).contains("match.iou_threshold"));
    let o = curate_out(&["stage", "segment", "--input", s(&input), "--out", s(&w)]);
    assert_eq!(code(&o), 1);
    assert!(text(&o.stderr).contains("unknown stage `segment`"));
    let empty = t.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = curate_out(&["run", "--input", s(&empty), "--out", s(&w)]);
    assert_eq!(code(&o), 1);
    assert!(text(&o.stderr).contains("no panoramas found"));
    let o = curate_out(&["run", "--out", s(&w)]);
    assert_eq!(code(&o), 1, "missing --input is a usage error");
    assert!(!w.join("work").exists(), "nothing ran");
    let o = curate_out(&["--version"]);
    assert_eq!(code(&o), 0);
}

#[test]
fn the_run_record_lists_the_stages_that_ran_and_disabled_ones_leave_no_trace() {
    let t = tmp();
    let w = t.path().join("W");
    let o = Curate::fixtures_run(&fixture("synth"), &w).arg("--limit").arg("1").expect(0);
    let v = latest_record(&w);
    let ran: Vec<String> =
        v["stages"].as_array().unwrap().iter().map(|s| s.as_str().unwrap().to_string()).collect();
    assert_eq!(ran, ["project", "sam3", "panst3r", "match", "export"], "verify is disabled");
    let item = w.join("work/synth/scene_0000/pano_00");
    for stage in &ran {
        assert_eq!(json(&item.join(format!("{stage}/stage.json")))["status"], "done", "{stage}");
        assert_eq!(v["totals"][stage]["ran"], 1, "{stage}");
    }
    assert!(!item.join("verify").exists(), "the disabled verifier left no trace");
    assert!(
        o.stderr().contains("stages: project → sam3 → panst3r → match → export"),
        "{}",
        o.stderr()
    );
    assert!(v["config"].as_str().unwrap().contains("[projection]"), "effective config saved");
    assert!(w.join("config.toml").exists());
    // A disabled stage cannot be run alone either.
    let o = Curate::fixtures_run(&fixture("synth"), &w).only("verify").expect(1);
    assert!(
        o.stderr().contains("stage `verify` is disabled by the configuration"),
        "{}",
        o.stderr()
    );
}

/// The newest run record of a work directory.
fn latest_record(w: &Path) -> serde_json::Value {
    let runs = tree(&w.join("runs"));
    let (_, bytes) = runs.iter().next_back().expect("a run record");
    serde_json::from_slice(bytes).unwrap()
}

/// Per item, per stage, the state `status --items --json` reports.
fn states(w: &Path) -> std::collections::BTreeMap<String, serde_json::Value> {
    let v = Curate::new("status").out(w).arg("--items").arg("--json").output().json();
    v["per_item"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| (i["item"].as_str().unwrap().to_string(), i["stages"].clone()))
        .collect()
}

#[test]
fn status_and_run_agree_on_failed_blocked_stale_missing_and_fresh_items() {
    let t = tmp();
    let input = fixture_copies(t.path(), 6);
    let w = t.path().join("W");
    let run = |only: &str| Curate::fixtures_run(&input, &w).only(only).output();
    assert_eq!(run("project").code(), 0);
    assert_eq!(run("panst3r").code(), 0);
    // p000: a corrupt source that fails `project`; p001: a new image (stale); p003: its
    // project record gone (missing); p002, p004, p005 untouched.
    let p =
        |name: &str| input.join(format!("s{}/{name}.jpg", name[1..].parse::<usize>().unwrap() % 3));
    let good = std::fs::read(p("p000")).unwrap();
    std::fs::write(p("p000"), &good[..good.len() / 2]).unwrap();
    assert_eq!(run("project").code(), 3, "the corrupt item fails");
    std::fs::copy(fixture("synth/scene_0002/pano_01/rgb.jpg"), p("p001")).unwrap();
    std::fs::remove_file(w.join("work/folder/s0/p003/project/stage.json")).unwrap();

    let s = states(&w);
    let state =
        |item: &str, stage: &str| s[&format!("folder/{item}")][stage].as_str().unwrap().to_string();
    assert_eq!(state("s0/p000", "project"), "failed");
    assert_eq!(state("s1/p001", "project"), "stale");
    assert_eq!(state("s0/p003", "project"), "missing");
    for i in ["s0/p000", "s1/p001", "s0/p003"] {
        assert_eq!(state(i, "panst3r"), "blocked", "{i}: its project is not fresh");
    }
    for i in ["s2/p002", "s1/p004", "s2/p005"] {
        assert_eq!(
            (state(i, "project"), state(i, "panst3r")),
            ("done".into(), "done".into()),
            "{i}"
        );
    }
    let count = |stage: &str, st: &str| s.values().filter(|v| v[stage] == st).count() as u64;

    // `run` sees the same: panst3r skips the fresh ones and is blocked on the others…
    assert_eq!(run("panst3r").code(), 3, "blocked items are reported");
    let t_pan = &latest_record(&w)["totals"]["panst3r"];
    assert_eq!(t_pan["skipped"], count("panst3r", "done"));
    assert_eq!(t_pan["blocked"], count("panst3r", "blocked"));
    assert_eq!(t_pan["ran"], 0);
    // …and project reruns the stale and missing ones, fails the failed one again, skips
    // the fresh ones.
    assert_eq!(run("project").code(), 3);
    let t_proj = &latest_record(&w)["totals"]["project"];
    assert_eq!(t_proj["ran"], count("project", "stale") + count("project", "missing"));
    assert_eq!(t_proj["failed"], count("project", "failed"));
    assert_eq!(t_proj["skipped"], count("project", "done"));

    // Afterwards: the missing item's project came back with the same fingerprint, so its
    // panst3r is fresh again; the changed image's panst3r is stale; the failed one blocks.
    let s = states(&w);
    let state =
        |item: &str, stage: &str| s[&format!("folder/{item}")][stage].as_str().unwrap().to_string();
    assert_eq!(state("s0/p003", "panst3r"), "done");
    assert_eq!(state("s1/p001", "panst3r"), "stale");
    assert_eq!(state("s0/p000", "panst3r"), "blocked");
}

/// Mounts a tmpfs of `size` at `dir`, or fails the test: it only runs where mounting is
/// expected to work.
fn mount_tmpfs(dir: &Path, size: &str) {
    std::fs::create_dir_all(dir).unwrap();
    let o = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs", s(dir)])
        .output()
        .expect("running mount");
    assert!(
        o.status.success(),
        "mounting a {size} tmpfs at {} failed (this test needs root; make full-disk-test): {}",
        dir.display(),
        text(&o.stderr)
    );
}

// Ignored because it needs root to mount a small tmpfs; `make test` runs it (`make
// full-disk-test`) when it runs as root, and there a failed mount fails the test.
#[test]
#[ignore = "needs root to mount a 2 MiB tmpfs: make full-disk-test"]
fn a_full_disk_stops_the_run_and_keeps_what_was_finished() {
    let t = tmp();
    let input = fixture_copies(t.path(), 12);
    let w = t.path().join("W");
    mount_tmpfs(&w, "2m");
    let o = curate_out(&[
        "run",
        "--only",
        "project",
        "--jobs",
        "1",
        "--input",
        s(&input),
        "--out",
        s(&w),
    ]);
    let listing = tree(&w.join("work"));
    let _ = std::process::Command::new("umount").arg(&w).output();
    assert_eq!(code(&o), 2, "a full disk is fatal: {}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(err.contains("disk is full"), "{err}");
    // The first write that failed is the one reported, with its item and file; later
    // failures (the manifest, the run record) do not replace it.
    let stopped = err.lines().find(|l| l.starts_with("stopped: ")).expect("a `stopped:` line");
    assert!(stopped.contains("stopped: folder/s"), "names the item: {stopped}");
    assert!(stopped.contains("/work/folder/s"), "names the file: {stopped}");
    assert!(!err.contains("error: writing labels/manifest.jsonl"), "{err}");
    let done = listing.keys().filter(|k| k.ends_with("project/stage.json")).count();
    assert!((1..12).contains(&done), "{done} items finished before the disk filled");
    assert!(!listing.keys().any(|k| k.ends_with(".tmp")), "no temporary file is left");
    // On a disk with room, the same work directory resumes: the finished items are kept.
    let w2 = t.path().join("W2");
    std::fs::create_dir_all(&w2).unwrap();
    for (k, v) in &listing {
        let p = w2.join("work").join(k);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, v).unwrap();
    }
    let o = curate_out(&["run", "--only", "project", "--input", s(&input), "--out", s(&w2)]);
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let expect = format!("ran {:>5}  fresh {:>5}", 12 - done, done);
    assert!(text(&o.stderr).contains(&expect), "{expect}: {}", text(&o.stderr));
}
