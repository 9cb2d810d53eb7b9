//! `curate review`: a curator's decisions back into the work directory. `apply` takes the
//! decisions file the audit report saves; `import` (see `review::voc`) the masks a person
//! corrected in an annotation tool. Both check every decision against the work directory
//! before writing anything, then record them (see [`crate::overrides`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config::Config;
use crate::datasets::ItemKey;
use crate::overrides::{Action, ItemOverrides, Override, OverrideError, Provenance, append_log};
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;

/// Why decisions could not be applied (nothing was written).
#[derive(Debug, thiserror::Error)]
pub enum ReviewError {
    /// The decisions file cannot be read.
    #[error("{path}: {detail}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// A decision does not fit the work directory.
    #[error("{file}: decision {index} ({item} mask {mask}): {detail}")]
    Decision {
        /// The file.
        file: PathBuf,
        /// 1-based position in the file.
        index: usize,
        /// Its item.
        item: String,
        /// Its mask.
        mask: u32,
        /// What is wrong.
        detail: String,
    },
    /// Writing.
    #[error(transparent)]
    Write(#[from] OverrideError),
    /// Locking the work directory.
    #[error("{0}")]
    Lock(String),
}

/// A decision as the audit report saves it.
#[derive(Debug, Clone, Deserialize)]
struct Saved {
    item: String,
    mask: u32,
    /// The fingerprint of the `sam3` result the mask id belongs to (reports since issue 20).
    #[serde(default)]
    masks: Option<String>,
    action: Action,
    #[serde(default)]
    label: Option<String>,
    #[serde(default)]
    who: Option<String>,
    #[serde(default)]
    why: Option<String>,
    #[serde(default)]
    when: Option<String>,
}

#[derive(Debug, Deserialize)]
struct DecisionsFile {
    format: String,
    /// The work directory of the report it was saved from.
    #[serde(default)]
    work: Option<PathBuf>,
    #[serde(default)]
    saved: Option<String>,
    decisions: Vec<Saved>,
}

/// An item's mask ids, each mask's matched class, and the fingerprint of its masks.
type ItemMasks = (Vec<u32>, BTreeMap<u32, Option<u32>>, Option<String>);

/// What `apply` recorded.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Applied {
    /// Decisions recorded.
    pub decisions: usize,
    /// Of which: remove, restore, relabel.
    pub by_action: BTreeMap<String, usize>,
    /// Items whose overrides changed.
    pub items: usize,
}

/// Applies the decisions file `file` to the work directory `out` (judged with its effective
/// `config`); `who` and `why` fill in what the file does not say.
pub fn apply(
    file: &Path,
    out: &Path,
    config: &Config,
    who: Option<&str>,
    why: Option<&str>,
) -> Result<Applied, ReviewError> {
    let bad = |detail: String| ReviewError::File { path: file.to_path_buf(), detail };
    let text = std::fs::read_to_string(file).map_err(|e| bad(e.to_string()))?;
    let parsed: DecisionsFile =
        serde_json::from_str(&text).map_err(|e| bad(format!("not a decisions file: {e}")))?;
    if parsed.format != "curate-decisions/1" {
        return Err(bad(format!("format `{}`, expected `curate-decisions/1`", parsed.format)));
    }
    let vocab = Vocabulary::load(&config.vocabulary.classes).map_err(bad)?;
    if !config.sam3.enabled {
        return Err(bad(
            "this work directory runs without SAM3 (`--no-sam3`): there are no masks to decide on"
                .into(),
        ));
    }
    // Mask ids belong to one work directory's current masks.
    if let Some(from) = &parsed.work
        && let (Ok(a), Ok(b)) = (from.canonicalize(), out.canonicalize())
        && a != b
    {
        return Err(bad(format!(
            "saved from the report of {}, not of {}: mask ids belong to one work directory; apply it there",
            from.display(),
            out.display()
        )));
    }
    // Held to the end: no run replaces the masks while they are checked and decided on.
    let _lock = crate::lock::acquire_review(out).map_err(ReviewError::Lock)?;
    let work = WorkDir::new(out);
    let source = file.file_name().map(|n| format!("review apply {}", n.to_string_lossy()));
    let now = crate::timefmt::iso_utc(crate::timefmt::now_unix_ms());
    let mut checked: Vec<Override> = Vec::new();
    // Checks every decision before writing any.
    let mut cache: BTreeMap<String, ItemMasks> = BTreeMap::new();
    for (i, d) in parsed.decisions.iter().enumerate() {
        let fail = |detail: String| ReviewError::Decision {
            file: file.to_path_buf(),
            index: i + 1,
            item: d.item.clone(),
            mask: d.mask,
            detail,
        };
        let key = ItemKey::parse(&d.item)
            .ok_or_else(|| fail("not an item of the form dataset/scene/image".into()))?;
        let dir = work.item_dir(&key);
        if !cache.contains_key(&d.item) {
            let masks = read_json::<Vec<crate::stages::sam3::MaskRecord>>(
                &crate::stages::sam3::MASKS.path(&dir),
            )
            .map_err(|e| {
                fail(format!("{e}; is this the work directory the report was made from?"))
            })?;
            let matches = read_json::<crate::stages::matching::Matches>(
                &crate::stages::matching::MATCHES.path(&dir),
            )
            .map_err(|e| fail(e.to_string()))?;
            let labels = matches.masks.iter().map(|m| (m.mask, m.label)).collect();
            let fp =
                crate::store::StageRecord::read(&dir.join(crate::stages::StageId::Sam3.name()))
                    .ok()
                    .flatten()
                    .map(|r| r.fingerprint);
            cache.insert(d.item.clone(), (masks.iter().map(|m| m.id).collect(), labels, fp));
        }
        let (ids, matched, fp) = &cache[&d.item];
        if let Some(want) = &d.masks
            && fp.as_ref() != Some(want)
        {
            return Err(fail(format!(
                "the decision is on masks {want}, the item's masks are now {}: they changed since the report \
                 (a `--from sam3` run, another setting's work directory); audit again and decide on the new masks",
                fp.as_deref().unwrap_or("missing")
            )));
        }
        if !ids.contains(&d.mask) {
            return Err(fail(
                "the item has no such mask (the work directory changed since the report?)".into(),
            ));
        }
        let label_id = match (d.action, &d.label) {
            (Action::Relabel, Some(l)) => Some(
                vocab
                    .names()
                    .iter()
                    .position(|n| n == l)
                    .map(|p| p as u32)
                    .ok_or_else(|| fail(format!("`{l}` is not a class of the vocabulary")))?,
            ),
            (Action::Relabel, None) => return Err(fail("relabel needs a label".into())),
            (Action::Restore, _) if matched.get(&d.mask).copied().flatten().is_none() => {
                return Err(fail(
                    "the mask has no matched class to restore: relabel it instead".into(),
                ));
            }
            _ => None,
        };
        checked.push(Override {
            item: d.item.clone(),
            mask: d.mask,
            action: d.action,
            label: label_id.map(|_| d.label.clone().unwrap_or_default()),
            label_id,
            by: Provenance {
                who: d.who.clone().or_else(|| who.map(str::to_string)),
                why: d.why.clone().or_else(|| why.map(str::to_string)),
                when: d.when.clone().or_else(|| parsed.saved.clone()).or_else(|| Some(now.clone())),
                source: source.clone(),
            },
        });
    }
    let applied = crate::lock::with_manifest_lock(out, || record(&work, &checked))
        .map_err(ReviewError::Lock)??;
    Ok(applied)
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
    let b = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    serde_json::from_slice(&b).map_err(|e| format!("parsing {}: {e}", path.display()))
}

/// Appends checked decisions to the log and updates each item's effective overrides.
pub fn record(work: &WorkDir, decisions: &[Override]) -> Result<Applied, ReviewError> {
    append_log(work.root(), decisions)?;
    let mut by_item: BTreeMap<&str, Vec<&Override>> = BTreeMap::new();
    for d in decisions {
        by_item.entry(&d.item).or_default().push(d);
    }
    let mut applied = Applied { decisions: decisions.len(), ..Default::default() };
    for d in decisions {
        let name = serde_json::to_value(d.action).ok().and_then(|v| v.as_str().map(str::to_string));
        *applied.by_action.entry(name.unwrap_or_default()).or_default() += 1;
    }
    for (item, ds) in by_item {
        let Some(key) = ItemKey::parse(item) else { continue };
        let dir = work.item_dir(&key);
        let mut ov = ItemOverrides::read(&dir)?.unwrap_or_default();
        let before = ov.clone();
        for d in ds {
            ov.masks.insert(d.mask, d.clone());
        }
        if ov != before {
            ov.write(&dir)?;
            applied.items += 1;
        }
    }
    Ok(applied)
}
