//! `curate review import`: maps a person corrected in an annotation tool (a VOC folder
//! from CVAT, a Label Studio export) become each item's pixel override — the pixels that
//! differ from the labels curate exported. The format modules decode; this one checks the
//! items and records, with everything checked before anything is written.

use std::collections::BTreeMap;

use rayon::prelude::*;

use super::PackError;
use crate::config::Config;
use crate::freshness::ItemStates;
use crate::overrides::{ItemOverrides, KEEP, PixelPatch, Provenance};
use crate::pipeline::plan;
use crate::stages::export::{LabelSource, label_source};
use crate::store::{hash_bytes, write_atomic};
use crate::workdir::WorkDir;

/// Where the patches of `review import` go, relative to the item directory.
pub const PATCH_FILE: &str = "overrides/pixels.png";

/// What `review import` found and recorded.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Imported {
    /// Masks (VOC files, annotated Label Studio tasks) read.
    pub files: usize,
    /// Items whose pixel overrides changed.
    pub items_changed: usize,
    /// Pixels that differ from the labels curate exported, over all items.
    pub pixels: u64,
    /// Files that name no item of the work directory.
    pub unmatched: Vec<String>,
    /// Label Studio tasks without an annotation (left alone).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unannotated: Option<usize>,
}

/// Who recorded an import, and from what.
pub struct ImportBy<'a> {
    /// The file or folder imported (recorded as the override's source).
    pub source: Option<&'a str>,
    /// Who.
    pub who: Option<&'a str>,
    /// Why.
    pub why: Option<&'a str>,
}

/// One item's imported map, checked, before anything is written.
struct Patch {
    dir: std::path::PathBuf,
    patch: Vec<u8>,
    pixels: u64,
}

/// The map the import is compared with: the packed map at the working size as the export
/// composes it, without the pixel patch of an earlier import (so importing the same edit
/// twice records the same patch).
pub(super) fn base_map(
    states: &ItemStates,
    source: LabelSource,
    config: &Config,
) -> Result<Vec<u8>, PackError> {
    super::working_map(states, source, config, false)
}

/// The fingerprint of [`base_map`]: `label-studio` tasks carry it, and the import refuses a
/// task whose item's labels changed since the pack.
pub(super) fn base_fingerprint(map: &[u8], config: &Config) -> String {
    let (w, h) = (config.erp.width, config.erp.width / 2);
    let mut bytes = format!("{w}x{h}:").into_bytes();
    bytes.extend_from_slice(map);
    hash_bytes(&bytes)
}

/// An imported map at the size curate packed it (`iw` × `ih`: the working size, or the
/// source's with `export.original_size`) brought to the working size; `what` names it.
pub(super) fn to_working(
    values: Vec<u8>,
    (iw, ih): (u32, u32),
    config: &Config,
    states: &ItemStates,
    what: &str,
) -> Result<Vec<u8>, PackError> {
    let (w, h) = (config.erp.width, config.erp.width / 2);
    if (iw, ih) == (w, h) {
        return Ok(values);
    }
    let key = states.record.key().as_path();
    // `export.original_size`: the pack's masks have the source's size; the overrides live
    // at the working size (nearest neighbour on centres, as the export resizes).
    let (sw, sh) = crate::imageio::oriented_dimensions(&states.record.rgb)
        .map_err(|source| PackError::Image { item: key.clone(), source })?;
    if config.export.original_size && (iw, ih) == (sw, sh) {
        return Ok(projection::resize_nearest(&values, iw, ih, w, h));
    }
    Err(PackError::Usage(format!(
        "{what}: {iw}×{ih}, but {key}'s labels are {w}×{h}{}; import the masks at the size curate \
         packed them",
        if config.export.original_size {
            format!(" (or {sw}×{sh}, the source's)")
        } else {
            String::new()
        }
    )))
}

/// The label size of an item: the working size, or the source's with
/// `export.original_size`.
pub(super) fn label_size(states: &ItemStates, config: &Config) -> Result<(u32, u32), PackError> {
    if !config.export.original_size {
        return Ok((config.erp.width, config.erp.width / 2));
    }
    crate::imageio::oriented_dimensions(&states.record.rgb)
        .map_err(|source| PackError::Image { item: states.record.key().as_path(), source })
}

/// Records the edited maps of `entries` (`(item name in the pack, what to decode)`):
/// `unmatched` says what a name that is no item of the work directory means (`None`: it is
/// reported and left alone); `decode` gives an entry's map at the working size.
pub(super) fn import_maps<T: Send>(
    work: &WorkDir,
    config: &Config,
    entries: Vec<(String, T)>,
    unmatched: impl Fn(&str, &T) -> Option<PackError>,
    decode: impl Fn(&T, &ItemStates) -> Result<Vec<u8>, PackError> + Sync,
    by: &ImportBy<'_>,
) -> Result<Imported, PackError> {
    let stages = plan(config, work)?;
    let source = label_source(config);
    let needed = source.stage();
    let (w, h) = (config.erp.width, config.erp.width / 2);
    let states: Vec<ItemStates> = work
        .known_items()
        .into_par_iter()
        .map(|r| ItemStates::evaluate(&stages, work, r))
        .collect();
    let mut by_name: BTreeMap<String, ItemStates> = BTreeMap::new();
    for s in states {
        by_name.insert(super::item_name(&s.record.key()), s);
    }
    let mut report = Imported { files: entries.len(), ..Default::default() };
    let mut work_items = Vec::new();
    for (name, entry) in entries {
        match by_name.remove(&name) {
            Some(s) => work_items.push((s, entry)),
            None => match unmatched(&name, &entry) {
                Some(e) => return Err(e),
                None => report.unmatched.push(name),
            },
        }
    }
    let checked: Vec<Result<Patch, PackError>> = work_items
        .into_par_iter()
        .map(|(states, entry)| {
            let key = states.record.key().as_path();
            if !states.decision(needed).is_some_and(|d| d.is_fresh()) {
                return Err(PackError::Usage(format!(
                    "{key}: its {source} map is not fresh; run `curate run` first, then import"
                )));
            }
            let edited = decode(&entry, &states)?;
            let base = base_map(&states, source, config)?;
            let mut pixels = 0u64;
            let patch: Vec<u8> = edited
                .iter()
                .zip(&base)
                .map(|(&e, &b)| {
                    if e == b {
                        KEEP
                    } else {
                        pixels += 1;
                        e
                    }
                })
                .collect();
            Ok(Patch { dir: states.dir.clone(), patch, pixels })
        })
        .collect();
    let checked: Vec<Patch> = checked.into_iter().collect::<Result<_, _>>()?;
    let when = crate::timefmt::iso_utc(crate::timefmt::now_unix_ms());
    let write = || -> Result<usize, PackError> {
        let mut changed = 0;
        for p in &checked {
            let mut ov = ItemOverrides::read(&p.dir)
                .map_err(|e| PackError::Usage(e.to_string()))?
                .unwrap_or_default();
            let before = ov.clone();
            if p.pixels == 0 {
                ov.pixels = None;
            } else {
                let gray = projection::Gray8::from_raw(w, h, p.patch.clone())
                    .map_err(|e| PackError::Usage(format!("the patch: {e}")))?;
                let bytes = crate::imageio::png_gray(PATCH_FILE, &gray).map_err(|source| {
                    PackError::Image { item: p.dir.display().to_string(), source }
                })?;
                let hash = hash_bytes(&bytes);
                let same = ov.pixels.as_ref().is_some_and(|old| old.hash == hash);
                if !same {
                    write_atomic(&p.dir.join(PATCH_FILE), &bytes)?;
                    ov.pixels = Some(PixelPatch {
                        file: PATCH_FILE.into(),
                        hash,
                        pixels: p.pixels,
                        by: Provenance {
                            who: by.who.map(str::to_string),
                            why: by.why.map(str::to_string),
                            when: Some(when.clone()),
                            source: by.source.map(str::to_string),
                        },
                    });
                }
            }
            if ov != before {
                ov.write(&p.dir).map_err(|e| PackError::Usage(e.to_string()))?;
                changed += 1;
            }
        }
        Ok(changed)
    };
    report.items_changed =
        crate::lock::with_manifest_lock(work.root(), write).map_err(PackError::Usage)??;
    report.pixels = checked.iter().map(|p| p.pixels).sum();
    Ok(report)
}
