//! Which stages a configuration has, in order, and planning them for a run: specs always
//! (fingerprints, `status`, the triage), models only for the stages that have work.

use std::collections::{BTreeMap, BTreeSet};

use crate::config::Config;
use crate::stages::{
    LoadCtx, LoadError, ModelFile, StageId, StageRun, StageSpec, consensus, export, matching,
    panst3r, project, sam3, verify,
};
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;

/// A stage planned for a run or for `status`: its spec, the hashes of its model files, and
/// its run when it was loaded.
pub struct Planned {
    /// What the stage is.
    pub spec: StageSpec,
    /// `file:<key>` → content hash of each model file ("missing" when it is not there and
    /// the stage was not loaded).
    pub external: BTreeMap<String, String>,
    /// The loaded stage; `None` when no item needs it.
    pub run: Option<Box<dyn StageRun>>,
}

impl Planned {
    /// The stage.
    pub fn id(&self) -> StageId {
        self.spec.id()
    }
}

/// The configuration's class list (`vocabulary.classes`).
pub fn vocabulary(config: &Config) -> Result<Vocabulary, LoadError> {
    Vocabulary::load(&config.vocabulary.classes).map_err(LoadError::Config)
}

#[cfg(test)]
/// The stages of the pipeline this configuration enables, in order.
pub fn specs(config: &Config) -> Result<Vec<StageSpec>, LoadError> {
    specs_with(config, &vocabulary(config)?)
}

/// [`specs`] with the class list already loaded.
pub fn specs_with(config: &Config, vocab: &Vocabulary) -> Result<Vec<StageSpec>, LoadError> {
    let mut specs = vec![project::spec(config)?];
    if config.sam3.enabled {
        specs.push(sam3::spec(config)?);
    }
    specs.push(panst3r::spec(config, vocab)?);
    specs.push(matching::spec(config, vocab)?);
    // Without SAM3 masks there is nothing to verify.
    if config.verify.enabled && config.sam3.enabled {
        specs.push(verify::spec(config)?);
    }
    // Consensus decides SAM3 masks.
    if config.consensus.enabled && config.sam3.enabled {
        specs.push(consensus::spec(config)?);
    }
    specs.push(export::spec(config)?);
    Ok(specs)
}

/// Plans the configuration's stages: their specs and fingerprints, nothing loaded (`status`,
/// `audit`, `eval`, `pack`, and a run's triage before it knows what is left; [`load`] loads
/// the stages with work into the same plan). A model file that is not there is hashed as
/// `missing`.
pub fn plan(config: &Config, work: &WorkDir) -> Result<Vec<Planned>, LoadError> {
    plan_with(config, &vocabulary(config)?, work)
}

/// [`plan`] with the class list already loaded (a run loads it once for the plan and the
/// manifest).
pub fn plan_with(
    config: &Config,
    vocab: &Vocabulary,
    work: &WorkDir,
) -> Result<Vec<Planned>, LoadError> {
    let mut out = Vec::new();
    for spec in specs_with(config, vocab)? {
        let external = hashes_if_present(work, spec.models());
        out.push(Planned { spec, external, run: None });
    }
    Ok(out)
}

/// Loads the stages of an evaluated plan that `ids` names and are not loaded yet, in
/// pipeline order (their models checked and hashed, their server connected): the run's
/// triage and its load share one plan, built once.
pub fn load(
    stages: &mut [Planned],
    ids: &BTreeSet<StageId>,
    config: &Config,
    work: &WorkDir,
) -> Result<(), LoadError> {
    let ctx = LoadCtx { config };
    for planned in stages.iter_mut().filter(|p| ids.contains(&p.id()) && p.run.is_none()) {
        // Load first: a missing model gets the stage's own message with its hint.
        let run = planned.spec.load(&ctx)?;
        planned.external = hashes(work, planned.spec.models())?;
        planned.run = Some(run);
    }
    Ok(())
}

fn hashes(work: &WorkDir, files: &[ModelFile]) -> Result<BTreeMap<String, String>, LoadError> {
    let cache = work.model_hash_cache();
    let mut out = BTreeMap::new();
    for f in files {
        if f.path.as_os_str().is_empty() {
            continue;
        }
        let h = crate::models::model_hash(&f.path, &cache).map_err(|e| {
            LoadError::Unavailable(format!("hashing {} {}: {e}", f.key, f.path.display()))
        })?;
        out.insert(format!("file:{}", f.key), h);
    }
    Ok(out)
}

/// For `status`: hash what exists, so a moved or missing model shows as stale, not as an
/// error.
fn hashes_if_present(work: &WorkDir, files: &[ModelFile]) -> BTreeMap<String, String> {
    let present: Vec<ModelFile> = files.iter().filter(|f| f.path.is_file()).cloned().collect();
    let mut h = hashes(work, &present).unwrap_or_default();
    for f in files {
        if !f.path.as_os_str().is_empty() && !f.path.is_file() {
            h.insert(format!("file:{}", f.key), "missing".into());
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(config: &Config) -> Vec<StageId> {
        specs(config).unwrap().iter().map(StageSpec::id).collect()
    }

    #[test]
    fn the_pipeline_follows_the_configuration() {
        let all = Config::load(None, &["consensus.enabled=true".into()]).unwrap();
        assert_eq!(ids(&all), StageId::ALL.to_vec());
        // Consensus is off by default (the paper labels each panorama alone).
        let paper = Config::load(None, &[]).unwrap();
        let without: Vec<StageId> =
            StageId::ALL.into_iter().filter(|&s| s != StageId::Consensus).collect();
        assert_eq!(ids(&paper), without);
        let no_verify = Config::load(None, &["verify.enabled=false".into()]).unwrap();
        assert!(!ids(&no_verify).contains(&StageId::Verify));
        // Without SAM3 there are no masks to verify, whatever verify.enabled says.
        let no_sam3 = Config::load(None, &["sam3.enabled=false".into()]).unwrap();
        assert_eq!(
            ids(&no_sam3),
            vec![StageId::Project, StageId::Panst3r, StageId::Match, StageId::Export]
        );
    }

    #[test]
    fn upstream_stages_come_first_and_follow_the_label_source() {
        let consensus = |more: &[&str]| -> Vec<String> {
            std::iter::once("consensus.enabled=true")
                .chain(more.iter().copied())
                .map(String::from)
                .collect()
        };
        for sets in [
            vec![],
            vec!["verify.enabled=false".to_string()],
            vec!["sam3.enabled=false".into()],
            consensus(&[]),
            consensus(&["verify.enabled=false"]),
        ] {
            let config = Config::load(None, &sets).unwrap();
            let specs = specs(&config).unwrap();
            let order: Vec<StageId> = specs.iter().map(StageSpec::id).collect();
            for s in &specs {
                for up in s.upstream() {
                    let (i, j) = (
                        order.iter().position(|x| x == up),
                        order.iter().position(|x| *x == s.id()),
                    );
                    assert!(i.is_some() && i < j, "{sets:?}: {} needs {up} before it", s.id());
                }
            }
            // Export reads the last map: consensus where it runs, else verified, else matched.
            let export = specs.iter().find(|s| s.id() == StageId::Export).unwrap();
            let last = [StageId::Consensus, StageId::Verify, StageId::Match]
                .into_iter()
                .find(|s| order.contains(s))
                .unwrap();
            assert!(export.upstream().contains(&last), "{sets:?}");
        }
    }

    #[test]
    fn evaluate_mode_loads_nothing_and_marks_missing_models() {
        let dir = tempfile::tempdir().unwrap();
        let work = WorkDir::new(dir.path());
        // The default model paths do not exist here: planning for status must still work.
        let config = Config::load(None, &[]).unwrap();
        let mut planned = plan(&config, &work).unwrap();
        assert!(planned.iter().all(|p| p.run.is_none()));
        let sam3 = planned.iter().find(|p| p.id() == StageId::Sam3).unwrap();
        assert_eq!(sam3.external.get("file:sam3.encoder").map(String::as_str), Some("missing"));
        // Loading a stage whose model is missing fails before any work, naming the file.
        let err = load(&mut planned, &[StageId::Sam3].into(), &config, &work)
            .expect_err("a missing model must stop the plan");
        assert!(err.to_string().contains("vision_encoder.onnx"), "{err}");
        assert_eq!(err.exit_code(), 2);
    }

    #[test]
    fn params_fingerprints_change_only_with_their_own_keys() {
        let base = Config::load(None, &[]).unwrap();
        let fp = |c: &Config| -> BTreeMap<StageId, String> {
            specs(c).unwrap().iter().map(|s| (s.id(), s.params_fp().to_string())).collect()
        };
        let a = fp(&base);
        let tau = fp(&Config::load(None, &["match.iou_threshold=0.6".into()]).unwrap());
        let changed: Vec<StageId> = a.keys().copied().filter(|k| a[k] != tau[k]).collect();
        assert_eq!(changed, vec![StageId::Match]);
        // Server addresses and client limits do not change any verdict.
        let url = fp(&Config::load(
            None,
            &["verify.base_url=http://10.0.0.1:9/v1".into(), "verify.concurrency=64".into()],
        )
        .unwrap());
        assert_eq!(a, url);
        // Model paths are not parameters (their content hash is an input).
        let enc = fp(&Config::load(None, &["sam3.encoder=/elsewhere/enc.onnx".into()]).unwrap());
        assert_eq!(a, enc);
    }
}
