//! What `curate pack` refuses before it writes anything: options that do not go together,
//! a target that is not empty or an earlier pack, a map the work directory does not make,
//! items whose names collide, an empty train split.

use std::path::Path;

use super::split::Split;
use super::{
    FRACTION, ImageMode, Item, PACK_MARKER, PackError, PackFormat, PackOptions, labelstudio,
};
use crate::config::Config;
use crate::pipeline::Planned;
use crate::stages::StageId;
use crate::stages::export::LabelSource;
use crate::workdir::WorkDir;

/// The options, each on its own and together, and the work directory and target.
pub(super) fn options(work: &WorkDir, opts: &PackOptions) -> Result<(), PackError> {
    if !(0.0..=1.0).contains(&opts.val_fraction) {
        return Err(PackError::Usage(format!("--val-fraction {}: {FRACTION}", opts.val_fraction)));
    }
    if !work.items_root().is_dir() {
        return Err(PackError::Usage(format!(
            "{} has no work/ folder: run `curate run --out {}` first",
            work.root().display(),
            work.root().display()
        )));
    }
    target(&opts.to, work)?;
    if opts.label_studio_root.is_some() && opts.format != PackFormat::LabelStudio {
        return Err(PackError::Usage("--label-studio-root is for --format label-studio".into()));
    }
    labelstudio::url_prefix(opts)?;
    if opts.shards.is_some() && opts.format != PackFormat::Hf {
        return Err(PackError::Usage("--shards parquet is for --format hf".into()));
    }
    if opts.shard_size.is_some() && opts.shards.is_none() {
        return Err(PackError::Usage("--shard-size is for --shards parquet".into()));
    }
    if opts.license.is_some() && opts.shards.is_none() {
        return Err(PackError::Usage(
            "--license is for the Hub card of --format hf --shards parquet".into(),
        ));
    }
    if opts.shards.is_some() && opts.images == ImageMode::Link {
        return Err(PackError::Usage(
            "--images link makes hard links, but --shards parquet embeds the image bytes in the \
             shards; use --images copy (the same bytes) or --images jpeg"
                .into(),
        ));
    }
    Ok(())
}

/// The map to pack is one this work directory's configuration makes.
pub(super) fn source(
    config: &Config,
    stages: &[Planned],
    source: LabelSource,
) -> Result<(), PackError> {
    if source == LabelSource::Verified && !stages.iter().any(|s| s.id() == StageId::Verify) {
        return Err(PackError::Usage(
            "--stage verified: the verifier is not part of this work directory's configuration \
             (verify.enabled = false, or no SAM3); use --stage matched"
                .into(),
        ));
    }
    if source == LabelSource::Consensus && !stages.iter().any(|s| s.id() == StageId::Consensus) {
        return Err(PackError::Usage(
            "--stage consensus: consensus is not part of this work directory's configuration \
             (consensus.enabled = false, or no SAM3); use --stage verified or matched"
                .into(),
        ));
    }
    if source == LabelSource::Matched && !config.sam3.enabled {
        return Err(PackError::Usage(
            "--stage matched: this work directory runs without SAM3, so it has no matched map"
                .into(),
        ));
    }
    Ok(())
}

/// The items' names in the pack's flat folders are unique, and the train split is not
/// empty unless everything was asked to be validation.
pub(super) fn items(items: &[Item], opts: &PackOptions) -> Result<(), PackError> {
    for pair in items.windows(2) {
        if pair[0].name == pair[1].name {
            return Err(PackError::Usage(format!(
                "{} and {} both become `{}` in the pack's flat folders; rename one scene or image",
                pair[0].key(),
                pair[1].key(),
                pair[0].name
            )));
        }
    }
    opts.format.check_images(items.iter().map(|i| (i.key(), i.image.ext())))?;
    if opts.val_fraction < 1.0 && !items.iter().any(|i| i.split == Split::Train) {
        let scenes: std::collections::BTreeSet<(&str, &str)> = items
            .iter()
            .map(|i| (i.states.record.dataset.as_str(), i.states.record.scene_id.as_str()))
            .collect();
        return Err(PackError::Usage(format!(
            "the train split would be empty: all {} scene(s) ({} panoramas) fall in validation \
             at --val-fraction {} (the split is by scene); lower --val-fraction, pack more \
             scenes, or pass --val-fraction 1 to pack everything as validation on purpose",
            scenes.len(),
            items.len(),
            opts.val_fraction
        )));
    }
    Ok(())
}

/// Checks that `to` may receive a pack: absent, empty, or an earlier pack.
fn target(to: &Path, work: &WorkDir) -> Result<(), PackError> {
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let (to_abs, work_abs) = (abs(to), abs(work.root()));
    if to_abs.starts_with(&work_abs) || work_abs.starts_with(&to_abs) {
        return Err(PackError::Usage(format!(
            "--to {} overlaps the work directory {}; write the pack elsewhere",
            to.display(),
            work.root().display()
        )));
    }
    match std::fs::read_dir(to) {
        Err(_) if !to.exists() => Ok(()),
        Err(e) => Err(PackError::Usage(format!("--to {}: {e}", to.display()))),
        Ok(mut entries) => {
            if to.join(PACK_MARKER).is_file() || entries.next().is_none() {
                Ok(())
            } else {
                Err(PackError::Usage(format!(
                    "--to {} is a folder that is neither empty nor a curate pack (no {PACK_MARKER}); \
                     choose an empty or new folder",
                    to.display()
                )))
            }
        }
    }
}
