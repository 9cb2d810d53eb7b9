//! Tests of the configuration: loading, overrides, layering and the range checks.

use super::*;
use std::path::Path;

fn write(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("c.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn defaults_are_the_papers() {
    let c = Config::load(None, &[]).unwrap();
    assert_eq!(c.projection.views, 5);
    assert_eq!(c.projection.overlap_h, 85);
    assert_eq!(c.matching.iou_threshold, 0.7);
    assert_eq!(c.verify.concurrency, 32);
}

#[test]
fn paper_toml_sets_every_export_key_with_its_default() {
    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper.toml");
    let c = Config::load(Some(&paper), &[]).unwrap();
    assert_eq!(c.export, ExportConfig::default());
    let text = std::fs::read_to_string(&paper).unwrap();
    let section = text.split("[export]").nth(1).unwrap();
    let keys = toml::Value::try_from(ExportConfig::default()).unwrap();
    for key in keys.as_table().unwrap().keys() {
        assert!(
            section.lines().any(|l| l.starts_with(&format!("{key} ="))),
            "configs/paper.toml does not set export.{key}"
        );
    }
}

#[test]
fn unknown_keys_name_the_key_and_the_alternatives() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "[projection]\nveiws = 4\n");
    let err = Config::load(Some(&p), &[]).unwrap_err().to_string();
    assert!(err.contains("projection.veiws") && err.contains("views"), "{err}");
    let err = Config::load(None, &["matc.iou_threshold=0.5".into()]).unwrap_err().to_string();
    assert!(err.contains("matc.iou_threshold"), "{err}");
}

#[test]
fn wrong_types_name_the_key() {
    let err = Config::load(None, &["projection.views=\"five\"".into()]).unwrap_err().to_string();
    assert!(err.contains("projection.views") && err.contains("five"), "{err}");
}

#[test]
fn out_of_range_values_name_the_key() {
    let err = Config::load(None, &["match.iou_threshold=1.5".into()]).unwrap_err().to_string();
    assert!(err.contains("match.iou_threshold"), "{err}");
    let err = Config::load(None, &["match.iou_threshold=1".into()]).unwrap_err().to_string();
    assert!(err.contains("match.iou_threshold") && err.contains("below 1"), "{err}");
    let err = Config::load(None, &["projection.overlap_h=250".into()]).unwrap_err().to_string();
    assert!(err.contains("projection"), "{err}");
}

#[test]
fn set_reads_toml_values_and_bare_strings() {
    let c = Config::load(
        None,
        &[
            "verify.model=Qwen/Qwen3-VL-8B-Instruct".into(),
            "match.iou_threshold=0.6".into(),
            "projection.fov_deg=90".into(),
            "verify.base_url=[\"http://a/v1\", \"http://b/v1\"]".into(),
        ],
    )
    .unwrap();
    assert_eq!(c.verify.model, "Qwen/Qwen3-VL-8B-Instruct");
    assert_eq!(c.matching.iou_threshold, 0.6);
    assert_eq!(c.projection.fov_deg, Some(90.0));
    assert_eq!(c.verify.base_url.0.len(), 2);
}

#[test]
fn file_paths_resolve_against_the_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "[sam3]\nencoder = \"m/enc.onnx\"\n");
    let c = Config::load(Some(&p), &[]).unwrap();
    assert_eq!(c.sam3.encoder, std::fs::canonicalize(dir.path()).unwrap().join("m/enc.onnx"));
}

#[test]
fn effective_config_round_trips() {
    let c = Config::load(None, &["projection.fov_deg=95.5".into()]).unwrap();
    let text = c.to_toml().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), &text);
    let back = Config::load(Some(&p), &[]).unwrap();
    // Relative paths are re-anchored at the file; everything else is unchanged.
    assert_eq!(back.projection, c.projection);
    assert_eq!(back.matching, c.matching);
    assert_eq!(back.verify, c.verify);
    assert_eq!(back.sam3.encoder, std::fs::canonicalize(dir.path()).unwrap().join(&c.sam3.encoder));
}
