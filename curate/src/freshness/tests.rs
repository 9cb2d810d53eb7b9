//! The decision table of [`decide`], one case per row, on real `stage.json` files.

use std::collections::BTreeMap;
use std::path::Path;

use super::*;
use crate::stages::{LoadError, StageSpec};
use crate::store::TOOL_VERSION;

fn planned(id: StageId, upstream: Vec<StageId>, source: bool, model: Option<&str>) -> Planned {
    let mut spec = StageSpec::new(id, serde_json::json!({"p": 1}), |_, _| {
        Err(LoadError::Config("not loadable in this test".into()))
    })
    .unwrap()
    .with_upstream(upstream);
    if source {
        spec = spec.with_source();
    }
    let external =
        model.map(|h| BTreeMap::from([("file:m".to_string(), h.to_string())])).unwrap_or_default();
    Planned { spec, external, run: None }
}

fn write_record(item: &Path, stage: StageId, status: StageStatus, fp: &str, version: &str) {
    let r = StageRecord {
        tool_version: version.into(),
        status,
        error: (status == StageStatus::Failed).then(|| "decoding x.jpg failed".into()),
        ..StageRecord::done_for_test(stage.name(), fp)
    };
    let dir = item.join(stage.name());
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("stage.json"), serde_json::to_vec(&r).unwrap()).unwrap();
}

fn decide_with(p: &Planned, item: &Path, done: &BTreeMap<StageId, String>) -> Decision {
    decide(p, &WorkDir::new(item), item, &mut || Ok("src".to_string()), done, Check::Sizes)
}

fn fingerprint(p: &Planned, item: &Path, done: &BTreeMap<StageId, String>) -> String {
    match decide_with(p, item, done) {
        Decision::Fresh(i) | Decision::Run { inputs: i, .. } => i.fingerprint,
        d => panic!("no inputs: {d:?}"),
    }
}

#[test]
fn the_decision_table() {
    let tmp = tempfile::tempdir().unwrap();
    let item = tmp.path();
    let up = BTreeMap::from([(StageId::Project, "fp-project".to_string())]);
    let p = planned(StageId::Panst3r, vec![StageId::Project], false, Some("h1"));
    let fp = fingerprint(&p, item, &up);

    // Never ran.
    assert_eq!(
        decide_with(&p, item, &up),
        Decision::Run { inputs: inputs(&p, item, &up), why: Why::Missing }
    );
    // Done with this fingerprint and this version.
    write_record(item, StageId::Panst3r, StageStatus::Done, &fp, TOOL_VERSION);
    assert!(decide_with(&p, item, &up).is_fresh());
    // Done with another fingerprint, or by another version: stale.
    write_record(item, StageId::Panst3r, StageStatus::Done, "other", TOOL_VERSION);
    assert_eq!(decide_with(&p, item, &up).state(), State::Stale);
    write_record(item, StageId::Panst3r, StageStatus::Done, &fp, "0.0.0-older");
    assert_eq!(decide_with(&p, item, &up).state(), State::Stale);
    // Failed with these inputs: must run, and status shows the error.
    write_record(item, StageId::Panst3r, StageStatus::Failed, &fp, TOOL_VERSION);
    let d = decide_with(&p, item, &up);
    assert_eq!(d.state(), State::Failed);
    assert_eq!(d.error(), Some("decoding x.jpg failed"));
    assert!(matches!(d, Decision::Run { .. }), "a failed stage reruns");
    // A failure with other inputs belongs to those inputs: stale.
    write_record(item, StageId::Panst3r, StageStatus::Failed, "other", TOOL_VERSION);
    assert_eq!(decide_with(&p, item, &up).state(), State::Stale);
    // Upstream not fresh: blocked, whatever the record says (also a failure on record).
    write_record(item, StageId::Panst3r, StageStatus::Failed, &fp, TOOL_VERSION);
    assert_eq!(decide_with(&p, item, &BTreeMap::new()), Decision::Blocked(StageId::Project));
    // A torn record counts as never written.
    std::fs::write(item.join("panst3r/stage.json"), b"{\"stage\": \"pan").unwrap();
    assert_eq!(decide_with(&p, item, &up).state(), State::Missing);
}

fn inputs(p: &Planned, item: &Path, done: &BTreeMap<StageId, String>) -> Inputs {
    match decide_with(p, item, done) {
        Decision::Fresh(i) | Decision::Run { inputs: i, .. } => i,
        d => panic!("{d:?}"),
    }
}

#[test]
fn the_fingerprint_follows_every_input() {
    let tmp = tempfile::tempdir().unwrap();
    let item = tmp.path();
    let up_a = BTreeMap::from([(StageId::Project, "a".to_string())]);
    let up_b = BTreeMap::from([(StageId::Project, "b".to_string())]);
    let p = planned(StageId::Export, vec![StageId::Project], true, Some("h1"));
    let i = inputs(&p, item, &up_a);
    assert_eq!(i.map.get("stage:project").map(String::as_str), Some("a"));
    assert_eq!(i.map.get("source").map(String::as_str), Some("src"));
    assert_eq!(i.map.get("file:m").map(String::as_str), Some("h1"));
    // Upstream fingerprint, model hash and source hash each change it.
    assert_ne!(i.fingerprint, inputs(&p, item, &up_b).fingerprint);
    let other_model = planned(StageId::Export, vec![StageId::Project], true, Some("h2"));
    assert_ne!(i.fingerprint, inputs(&other_model, item, &up_a).fingerprint);
    let d = decide(
        &p,
        &WorkDir::new(item),
        item,
        &mut || Ok("another image".to_string()),
        &up_a,
        Check::Sizes,
    );
    let Decision::Run { inputs: other, .. } = d else { panic!("{d:?}") };
    assert_ne!(i.fingerprint, other.fingerprint);
}

#[test]
fn an_unreadable_source_fails_the_stage_and_blocks_the_rest() {
    let tmp = tempfile::tempdir().unwrap();
    let work = WorkDir::new(tmp.path());
    let record = crate::datasets::Record {
        dataset: "synth".into(),
        scene_id: "s".into(),
        image_id: "i".into(),
        rgb: tmp.path().join("gone.jpg"),
        gt_label: None,
        gt_codec: None,
        pose: None,
        geometry: None,
    };
    let stages = vec![
        planned(StageId::Project, vec![], true, None),
        planned(StageId::Panst3r, vec![StageId::Project], false, None),
        planned(StageId::Match, vec![StageId::Project, StageId::Panst3r], false, None),
    ];
    let d = evaluate(&stages, &work, &record, Check::Sizes);
    assert!(matches!(&d[0].1, Decision::Failed(e) if e.contains("gone.jpg")), "{d:?}");
    assert_eq!(d[1].1, Decision::Blocked(StageId::Project));
    assert_eq!(d[2].1, Decision::Blocked(StageId::Project));
}

#[test]
fn evaluate_chains_fresh_fingerprints_down_the_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let work = WorkDir::new(tmp.path());
    let rgb = tmp.path().join("pano.jpg");
    std::fs::write(&rgb, b"bytes").unwrap();
    let record = crate::datasets::Record {
        dataset: "synth".into(),
        scene_id: "s".into(),
        image_id: "i".into(),
        rgb,
        gt_label: None,
        gt_codec: None,
        pose: None,
        geometry: None,
    };
    let stages = vec![
        planned(StageId::Project, vec![], true, None),
        planned(StageId::Panst3r, vec![StageId::Project], false, None),
    ];
    let dir = work.item_dir(&record.key());
    let d = evaluate(&stages, &work, &record, Check::Sizes);
    assert_eq!(d[0].1.state(), State::Missing);
    assert_eq!(d[1].1, Decision::Blocked(StageId::Project));
    // Mark project done with the fingerprint it would have: panst3r becomes runnable.
    let fp = match &d[0].1 {
        Decision::Run { inputs, .. } => inputs.fingerprint.clone(),
        other => panic!("{other:?}"),
    };
    write_record(&dir, StageId::Project, StageStatus::Done, &fp, TOOL_VERSION);
    let d = evaluate(&stages, &work, &record, Check::Sizes);
    assert!(d[0].1.is_fresh());
    assert_eq!(d[1].1.state(), State::Missing);
    // `evaluate` never writes: no source.json appeared.
    assert!(!dir.join(crate::workdir::SOURCE_RECORD).exists());
}
