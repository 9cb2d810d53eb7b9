//! What curate trusts and what it reads: damaged work directories heal, inputs are never
//! dropped without a word, a killed first run leaves a judgeable work directory, closed
//! pipes and signals end quietly (issue 12).

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

use crate::util::*;
use testkit::TestServer;

fn labels(w: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    tree(&w.join("labels"))
}

/// The fixtures' first scene (two panoramas), every stage, the verifier on a test server.
fn full_run(w: &Path, srv: &TestServer) -> Curate {
    Curate::fixtures_run(&fixture("synth"), w)
        .arg("--filter")
        .arg("synth/scene_0000/*")
        .vlm(&srv.base_url())
}

fn truncate(p: &Path) {
    let b = std::fs::read(p).unwrap();
    std::fs::write(p, &b[..b.len() / 2]).unwrap();
}

/// Same size, different bytes: only a hash check (or a reader) can tell.
fn garble(p: &Path) {
    let mut b = std::fs::read(p).unwrap();
    let n = b.len();
    for x in &mut b[n / 3..n / 3 + 16] {
        *x ^= 0x5a;
    }
    std::fs::write(p, &b).unwrap();
}

#[test]
fn damaged_artifacts_of_every_kind_are_found_rebuilt_and_the_labels_come_back_identical() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let w = t.path().join("W");
    full_run(&w, &srv).expect(0);
    let clean = labels(&w);
    assert_eq!(clean.len(), 4, "two label maps, classes.json, manifest.jsonl");
    let a = w.join("work/synth/scene_0000/pano_00");
    let b = w.join("work/synth/scene_0000/pano_01");

    // Missing and resized files: found by the cheap size check on every run.
    std::fs::remove_file(w.join("labels/synth/scene_0000/pano_00.png")).unwrap();
    truncate(&a.join("sam3/masks.json"));
    std::fs::remove_file(a.join("project/crops/04.png")).unwrap();
    truncate(&b.join("panst3r/regions.json"));
    truncate(&b.join("match/semantic_matched.png"));
    truncate(&b.join("verify/verdicts.jsonl"));
    let o = full_run(&w, &srv).expect(0);
    let err = o.stderr();
    for what in [
        "labels/synth/scene_0000/pano_00.png is missing",
        "masks.json is",
        "crops/04.png is missing",
        "regions.json is",
        "semantic_matched.png is",
        "verdicts.jsonl is",
    ] {
        assert!(err.contains(what), "the run says what was damaged ({what}):\n{err}");
    }
    assert_eq!(labels(&w), clean, "rebuilt byte for byte");
    let st = Curate::new("status").out(&w).arg("--json").expect(0).json();
    assert!(st["damaged"].as_array().unwrap().is_empty(), "{st}");

    // Same-size damage: `status --deep` and `run --verify-artifacts` compare hashes.
    garble(&a.join("project/crops/07.png"));
    let deep = Curate::new("status").out(&w).arg("--deep").arg("--json").expect(0).json();
    assert_eq!(deep["stages"]["project"]["damaged"], 1, "{deep}");
    let cheap = Curate::new("status").out(&w).arg("--json").expect(0).json();
    assert_eq!(cheap["stages"]["project"]["damaged"], 0, "the size check cannot see it");
    let o = full_run(&w, &srv).arg("--verify-artifacts").expect(0);
    assert!(
        o.stderr().contains("crops/07.png does not match its recorded content hash"),
        "{}",
        o.stderr()
    );
    assert_eq!(labels(&w), clean);

    // A damaged upstream artifact found by the stage that reads it: that stage fails once,
    // the upstream stage is marked, and the next run rebuilds both.
    let masks = b.join("sam3/masks.json");
    let mut bytes = std::fs::read(&masks).unwrap();
    bytes[0] = b'#';
    std::fs::write(&masks, &bytes).unwrap();
    let o = full_run(&w, &srv).arg("--from").arg("match").expect(3);
    assert!(o.stderr().contains("`sam3` is marked for rebuilding"), "{}", o.stderr());
    let st = Curate::new("status").out(&w).arg("--json").output().json();
    assert_eq!(st["stages"]["sam3"]["damaged"], 1, "{st}");
    full_run(&w, &srv).expect(0);
    assert_eq!(labels(&w), clean);
}

#[test]
fn an_out_folder_inside_the_input_is_never_read_as_input() {
    let t = tmp();
    let input = t.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    std::fs::copy(fixture("synth/scene_0000/pano_00/rgb.jpg"), input.join("room.jpg")).unwrap();
    let w = input.join("labels-out");
    for _ in 0..2 {
        Curate::fixtures_run(&input, &w).arg("--no-sam3").expect(0);
    }
    let items: Vec<String> =
        tree(&w.join("work")).keys().filter(|k| k.ends_with("item.json")).cloned().collect();
    assert_eq!(items, ["folder/root/room/item.json"], "one item, twice");
    let o = Curate::new("datasets").input(&input).expect(0);
    assert!(o.stdout().contains("a curate work directory"), "{}", o.stdout());
}

#[test]
fn skipped_inputs_are_named_by_run_and_listed_in_its_record_and_linked_folders_are_followed() {
    let t = tmp();
    let input = t.path().join("in");
    let elsewhere = t.path().join("elsewhere/scene_b");
    std::fs::create_dir_all(input.join("scene_a")).unwrap();
    std::fs::create_dir_all(&elsewhere).unwrap();
    std::fs::copy(fixture("synth/scene_0000/pano_00/rgb.jpg"), input.join("scene_a/p.jpg"))
        .unwrap();
    std::fs::copy(fixture("synth/scene_0001/pano_00/rgb.jpg"), elsewhere.join("q.jpg")).unwrap();
    image::RgbImage::new(300, 200).save(input.join("scene_a/photo.png")).unwrap();
    std::os::unix::fs::symlink(&elsewhere, input.join("scene_b")).unwrap();
    // A link back up: a loop, named and not followed.
    std::os::unix::fs::symlink(&input, input.join("scene_a/loop")).unwrap();
    let w = t.path().join("W");
    let o = Curate::fixtures_run(&input, &w).only("project").expect(0);
    let err = o.stderr();
    assert!(err.contains("skipped 2 input file(s)"), "{err}");
    assert!(err.contains("photo.png") && err.contains("not 2:1"), "{err}");
    assert!(err.contains("loop") && err.contains("already listed"), "{err}");
    let runs = tree(&w.join("runs"));
    let record: serde_json::Value = serde_json::from_slice(runs.values().next().unwrap()).unwrap();
    let skipped = record["skipped_inputs"].as_array().unwrap();
    assert_eq!(skipped.len(), 2, "{skipped:?}");
    assert!(w.join("work/folder/scene_b/q/project/stage.json").exists(), "the linked scene ran");
    assert!(w.join("work/folder/scene_a/p/project/stage.json").exists());
}

#[test]
fn status_after_a_killed_first_run_judges_with_that_runs_config() {
    let t = tmp();
    let w = t.path().join("W");
    let input = fixture("synth");
    // A non-default grid, so the defaults would call every project result stale.
    let mut child = Curate::fixtures_run(&input, &w)
        .set("projection.overlap_h=82")
        .set("sam3.points_per_side=8")
        .set("sam3.points_per_side_y=4")
        .arg("--jobs")
        .arg("1")
        .arg("--quiet")
        .spawn();
    let started = std::time::Instant::now();
    while started.elapsed() < Duration::from_secs(120) {
        let done =
            tree(&w.join("work")).keys().filter(|k| k.ends_with("panst3r/stage.json")).count();
        if done >= 1 {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!w.join("runs").exists(), "killed before it wrote a run record");
    let v = Curate::new("status").out(&w).arg("--json").output().json();
    let done = v["stages"]["project"]["done"].as_u64().unwrap();
    assert!(done >= 1, "the finished stages count as done under the run's config: {v}");
    assert_eq!(v["stages"]["project"]["stale"], 0, "{v}");
    assert!(v["stages"]["panst3r"]["done"].as_u64().unwrap() >= 1, "{v}");
}

/// Runs `curate args` with its stdout closed before it writes.
fn with_closed_stdout(args: &[&str]) -> std::process::Output {
    let mut child =
        curate().args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    drop(child.stdout.take());
    child.wait_with_output().unwrap()
}

#[test]
fn a_closed_stdout_ends_every_printing_command_quietly() {
    let t = tmp();
    let w = t.path().join("W");
    let input = fixture("synth");
    Curate::fixtures_run(&input, &w).only("project").expect(0);
    let inp = input.to_str().unwrap();
    let out = w.to_str().unwrap();
    for args in [
        vec!["datasets", "--input", inp],
        vec!["datasets", "--input", inp, "--json"],
        vec!["project", "--explain"],
        vec!["status", "--out", out, "--items"],
        vec!["status", "--out", out, "--json"],
    ] {
        let o = with_closed_stdout(&args);
        assert_eq!(code(&o), 0, "{args:?}: {}", text(&o.stderr));
        assert!(!text(&o.stderr).contains("panicked"), "{args:?}: {}", text(&o.stderr));
    }
}

#[test]
fn tiny_images_are_refused_and_exif_rotated_ones_are_turned_upright() {
    let t = tmp();
    let input = t.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    image::RgbImage::new(8, 4).save(input.join("tiny.png")).unwrap();
    let w = t.path().join("W");
    let o = Curate::fixtures_run(&input, &w).only("project").expect(3);
    assert!(o.stderr().contains("8x4, below the minimum panorama width 512"), "{}", o.stderr());

    // The same panorama stored upright and stored rotated with an EXIF orientation tag: the
    // crops are the same.
    let up = t.path().join("up");
    let rot = t.path().join("rot");
    std::fs::create_dir_all(&up).unwrap();
    std::fs::create_dir_all(&rot).unwrap();
    let pano = image::open(fixture("synth/scene_0000/pano_00/rgb.jpg")).unwrap().to_rgb8();
    let pano = image::imageops::resize(&pano, 1024, 512, image::imageops::FilterType::Triangle);
    pano.save(up.join("p.png")).unwrap();
    let script = r#"
import sys
from PIL import Image
im = Image.open(sys.argv[1])
# Stored turned 90° clockwise; orientation 8 tells a viewer to turn it back.
stored = im.transpose(Image.Transpose.ROTATE_270)
exif = Image.Exif()
exif[0x0112] = 8
stored.save(sys.argv[2], exif=exif.tobytes())
"#;
    let o = run(python().arg("-c").arg(script).arg(up.join("p.png")).arg(rot.join("p.png")));
    assert!(o.status.success());
    assert_eq!(image::image_dimensions(rot.join("p.png")).unwrap(), (512, 1024), "stored portrait");
    let (wu, wr) = (t.path().join("WU"), t.path().join("WR"));
    Curate::fixtures_run(&up, &wu).only("project").expect(0);
    Curate::fixtures_run(&rot, &wr).only("project").expect(0);
    let crops = |w: &Path| -> Vec<Vec<u8>> {
        tree(&w.join("work/folder/root/p/project/crops")).into_values().collect()
    };
    assert_eq!(crops(&wu).len(), 15);
    assert_eq!(crops(&wu), crops(&wr));
}

#[test]
fn labels_of_items_that_left_the_manifest_leave_labels_too() {
    let t = tmp();
    let w = t.path().join("W");
    let input = fixture("synth");
    Curate::fixtures_run(&input, &w).arg("--no-sam3").set("export.color_preview=true").expect(0);
    // Previews live in their own tree: nothing globbing labels/ picks one up.
    assert_eq!(tree(&w.join("labels-color")).len(), 6);
    assert!(tree(&w.join("labels")).keys().all(|k| !k.contains("color")));
    // Turn previews off and rerun one scene: its previews go; the manifest then lists only
    // that scene's items (the others' exports are stale), and their label files go with them.
    let o = Curate::fixtures_run(&input, &w)
        .arg("--no-sam3")
        .arg("--filter")
        .arg("synth/scene_0001/*")
        .expect(0);
    let files: Vec<String> = tree(&w.join("labels")).into_keys().collect();
    let manifest = std::fs::read_to_string(w.join("labels/manifest.jsonl")).unwrap();
    assert_eq!(manifest.lines().count(), 2, "{}", o.stderr());
    assert_eq!(
        files,
        [
            "classes.json",
            "manifest.jsonl",
            "synth/scene_0001/pano_00.png",
            "synth/scene_0001/pano_01.png"
        ],
        "labels/ holds exactly what the manifest lists"
    );
    let previews: Vec<String> = tree(&w.join("labels-color")).into_keys().collect();
    assert!(
        previews.is_empty(),
        "previews switched off or of stale exports are gone: {previews:?}"
    );
}

#[test]
fn a_decode_failure_counts_once_and_jobs_0_is_refused() {
    let t = tmp();
    let input = t.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    let good = std::fs::read(fixture("synth/scene_0000/pano_00/rgb.jpg")).unwrap();
    std::fs::write(input.join("bad.jpg"), &good[..good.len() / 3]).unwrap();
    std::fs::write(input.join("good.jpg"), &good).unwrap();
    let w = t.path().join("W");
    let o = Curate::fixtures_run(&input, &w)
        .set("sam3.points_per_side=8")
        .set("sam3.points_per_side_y=4")
        .expect(3);
    let v = {
        let runs = tree(&w.join("runs"));
        serde_json::from_slice::<serde_json::Value>(runs.values().next().unwrap()).unwrap()
    };
    let failed: u64 =
        v["totals"].as_object().unwrap().values().map(|t| t["failed"].as_u64().unwrap()).sum();
    assert_eq!(failed, 1, "one failure for one bad image: {}", o.stderr());
    assert!(o.stderr().contains("1 item(s) failed"), "{}", o.stderr());
    let o = Curate::fixtures_run(&input, &w).arg("--jobs").arg("0").expect(1);
    assert!(o.stderr().contains("--jobs"), "{}", o.stderr());
}

fn wait_for(w: &Path, suffix: &str, n: usize) {
    let started = std::time::Instant::now();
    while started.elapsed() < Duration::from_secs(120) {
        if tree(&w.join("work")).keys().filter(|k| k.ends_with(suffix)).count() >= n {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    panic!("{suffix} never appeared {n} time(s)");
}

#[test]
fn sigterm_finishes_the_items_in_flight_and_a_second_signal_stops_at_once() {
    let t = tmp();
    let input = fixture_copies(t.path(), 24);
    let w = t.path().join("W");
    let child = Curate::fixtures_run(&input, &w).only("project").arg("--jobs").arg("1").spawn();
    wait_for(&w, "project/stage.json", 1);
    signal(&child, 15);
    let o = child.wait_with_output().unwrap();
    assert_eq!(code(&o), 143, "128 + SIGTERM");
    let err = text(&o.stderr);
    assert!(err.contains("SIGTERM received: finishing the items in flight"), "{err}");
    assert!(err.contains("stopped by SIGTERM"), "{err}");
    let done = tree(&w.join("work")).keys().filter(|k| k.ends_with("project/stage.json")).count();
    assert!(done < 24, "it stopped early ({done} done)");
    assert!(!tree(&w).keys().any(|k| k.ends_with(".tmp")), "no temporary file is left");
    assert!(tree(&w.join("locks")).is_empty(), "the lock is released");
    assert!(w.join("runs").is_dir(), "the run record is written");
    // Twice: at once, lock released too. The whole pipeline, so that the second signal
    // lands while a model stage is still working on an item (a stop after the first signal
    // only waits for the stage steps in flight, which `project` alone finishes in a few
    // milliseconds).
    let child = Curate::fixtures_run(&input, &w).arg("--jobs").arg("1").spawn();
    wait_for(&w, "sam3/stage.json", 1);
    signal(&child, 2);
    std::thread::sleep(Duration::from_millis(20));
    signal(&child, 2);
    let o = child.wait_with_output().unwrap();
    assert_eq!(code(&o), 130, "128 + SIGINT: {}", text(&o.stderr));
    assert!(text(&o.stderr).contains("stopping now"), "{}", text(&o.stderr));
    assert!(tree(&w.join("locks")).is_empty(), "the lock is released");
    // And the next run finishes the rest.
    Curate::fixtures_run(&input, &w).only("project").expect(0);
}

/// Every file of a work directory that must not depend on timing: labels and artifacts,
/// without records (timings), the verifier's latencies and the run records.
fn timing_free(w: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    artifacts(w)
        .into_iter()
        .filter(|(k, _)| !k.ends_with("verdicts.jsonl") && !k.ends_with("verify-cache.jsonl"))
        .collect()
}

/// kill -9 at random moments across a full run with the verifier on, each kill followed by
/// a rerun (which the next kill may hit again), then a rerun to the end: the same labels
/// and artifacts as an uninterrupted run, and no temporary file. `CURATE_CRASH_KILLS` sets
/// how many kills (CI: 4; the figure in the issue's note comes from 20).
#[test]
fn kill_9_at_random_moments_then_rerun_gives_the_labels_of_an_uninterrupted_run() {
    let kills = crash_kills(4);
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let input = fixture("synth");
    let cheap = |c: Curate| c.set("sam3.points_per_side=12").set("sam3.points_per_side_y=6");
    let clean = t.path().join("clean");
    let started = std::time::Instant::now();
    cheap(Curate::fixtures_run(&input, &clean).vlm(&srv.base_url())).expect(0);
    let full = started.elapsed();
    let w = t.path().join("W");
    let moments = kill_moments(0x9e37_79b9_7f4a_7c15, full, kills);
    for &at in &moments {
        let mut child =
            cheap(Curate::fixtures_run(&input, &w).vlm(&srv.base_url()).arg("--quiet")).spawn();
        std::thread::sleep(at);
        let _ = child.kill(); // SIGKILL, or it had already finished
        let _ = child.wait();
    }
    let o = cheap(Curate::fixtures_run(&input, &w).vlm(&srv.base_url())).expect(0);
    eprintln!("{kills} kills at {moments:?} of a {full:?} run; last rerun:\n{}", o.stderr());
    let (a, b) = (timing_free(&clean), timing_free(&w));
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "the same files as an uninterrupted run"
    );
    for (k, v) in &a {
        assert!(b[k] == *v, "{k} differs from the uninterrupted run");
    }
    assert!(!tree(&w).keys().any(|k| k.ends_with(".tmp")), "no temporary file is left");
}
