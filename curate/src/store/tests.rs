//! Unit tests of the store.

use std::fs;

use super::*;

fn record(stage: &str) -> StageRecord {
    StageRecord::done_for_test(stage, "f")
}

#[test]
fn commit_publishes_artifacts_and_record_last_and_sweeps_stale_files() {
    let dir = tempfile::tempdir().unwrap();
    let stage = dir.path().join("project");
    let mut w = StageWriter::begin(&stage).unwrap();
    w.write("crops/00.png", b"a").unwrap();
    w.write("old.txt", b"x").unwrap();
    assert!(StageRecord::read(&stage).unwrap().is_none(), "no record before commit");
    w.commit(record("project")).unwrap();
    let r = StageRecord::read(&stage).unwrap().unwrap();
    assert!(r.is_fresh("f"));
    assert_eq!(r.artifacts().count(), 2);

    let mut w = StageWriter::begin(&stage).unwrap();
    assert!(w.previous_is_fresh("f"));
    w.write("crops/00.png", b"a").unwrap();
    assert!(stage.join("old.txt").exists(), "the previous result stays until commit");
    assert!(StageRecord::read(&stage).unwrap().is_some());
    w.commit(record("project")).unwrap();
    assert!(!stage.join("old.txt").exists(), "stale artifact swept");
    assert!(stage.join("crops/00.png").exists());

    // Dropped without commit: the previous result is untouched, nothing left beside it.
    let mut w = StageWriter::begin(&stage).unwrap();
    w.write("crops/00.png", b"b").unwrap();
    drop(w);
    assert_eq!(fs::read(stage.join("crops/00.png")).unwrap(), b"a");
    assert!(StageRecord::read(&stage).unwrap().unwrap().is_fresh("f"));
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1, "no staging directory left");
}

#[test]
fn identical_rewrites_keep_the_old_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.bin");
    assert!(write_atomic(&p, b"hello").unwrap());
    assert!(!write_atomic(&p, b"hello").unwrap());
    assert!(write_atomic(&p, b"world").unwrap());
    assert_eq!(fs::read(&p).unwrap(), b"world");
}

#[test]
fn a_swap_killed_half_way_is_repaired() {
    let dir = tempfile::tempdir().unwrap();
    let stage = dir.path().join("s");
    let mut w = StageWriter::begin(&stage).unwrap();
    w.write("a.txt", b"a").unwrap();
    w.commit(record("s")).unwrap();
    // Killed after the first rename: the previous result comes back.
    fs::rename(&stage, dir.path().join(".s.old")).unwrap();
    fs::create_dir_all(dir.path().join(".s.staging")).unwrap();
    StageWriter::begin(&stage).unwrap();
    assert_eq!(fs::read(stage.join("a.txt")).unwrap(), b"a");
    // Killed after the second: the replaced result goes.
    fs::create_dir_all(dir.path().join(".s.old")).unwrap();
    recover_item_dir(dir.path()).unwrap();
    assert!(!dir.path().join(".s.old").exists());
    assert!(stage.join("a.txt").exists());
}

#[test]
fn artifact_paths_cannot_escape() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = StageWriter::begin(dir.path()).unwrap();
    assert!(w.write("../evil", b"x").is_err());
    assert!(w.write("/etc/evil", b"x").is_err());
}

#[test]
fn sanitized_names_are_single_safe_components() {
    assert_eq!(sanitize_component("scene_00008"), "scene_00008");
    assert_eq!(sanitize_component("../../etc"), "_.._.._etc");
    assert_eq!(sanitize_component(".."), "_..");
    assert_eq!(sanitize_component(""), "_");
    assert_eq!(sanitize_component("a b/c"), "a_b_c");
    assert!(sanitize_component(&"x".repeat(300)).len() <= 120);
}

#[test]
fn names_of_every_script_stay_readable_and_distinct() {
    assert_eq!(sanitize_component("客厅"), "客厅");
    assert_eq!(sanitize_component("卧室"), "卧室");
    assert_eq!(sanitize_component("Küche"), "Küche");
    assert_eq!(sanitize_component("कमरा"), "कमरा", "vowel signs are kept");
    assert_eq!(sanitize_component("غرفة_1"), "غرفة_1");
    assert_eq!(sanitize_component("客厅 1"), "客厅_1", "ASCII as before");
    // Invisible characters cannot be kept: replaced, and the name hashed to stay unique.
    let a = sanitize_component("a\u{200b}b");
    let b = sanitize_component("a\u{feff}b");
    assert!(a.starts_with("a_b-") && b.starts_with("a_b-") && a != b, "{a} {b}");
    // Long names of multi-byte characters are cut at a character.
    let long = sanitize_component(&"客".repeat(100));
    assert!(long.len() <= 120 && long.starts_with("客"), "{long}");
    // Sanitising is idempotent (keys read back from files parse).
    for n in ["客厅", &a, &long, "_..", "a_b_c"] {
        assert_eq!(sanitize_component(n), n);
    }
}
