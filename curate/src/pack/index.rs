//! The files that describe a whole pack: the splits, the manifest, the class list,
//! `stats.json`, the format's own index files, the dataset card and the marker.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use super::split::Split;
use super::stats::{self, Tally};
use super::{PACK_MARKER, PackError, PackFormat, PackReport, card, json_bytes, layout, panoptic};
use crate::config::Config;
use crate::datasets::Pose;
use crate::stages::export::LabelSource;
use crate::store::{hash_canonical, write_atomic};

/// The manifest line of one packed item (`manifest.jsonl`, relative paths only).
#[derive(Debug, Serialize)]
struct PackLine<'a> {
    name: &'a str,
    split: Split,
    dataset: &'a str,
    scene_id: &'a str,
    image_id: &'a str,
    image: String,
    label: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    panoptic: Option<String>,
    /// hf parquet: the shard holding the row (`image` and `label` are then the `path` of
    /// its embedded files) and the row's index in it.
    #[serde(skip_serializing_if = "Option::is_none")]
    shard: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    row: Option<usize>,
    width: u32,
    height: u32,
    source_width: u32,
    source_height: u32,
    label_source: LabelSource,
    labelled_fraction: f64,
    classes: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pose: Option<&'a Pose>,
}

/// `stats.json`.
#[derive(Debug, Serialize)]
struct StatsFile {
    label_source: LabelSource,
    ignore_index: u8,
    total: stats::SplitStats,
    splits: BTreeMap<&'static str, stats::SplitStats>,
    left_out: BTreeMap<String, usize>,
}

/// The files that describe the whole pack: splits, stats, classes, manifest, the format's
/// index files, the card and the marker.
pub(super) fn write_index(
    dir: &Path,
    ctx: &layout::IndexCtx<'_>,
    config: &Config,
    left_out: &BTreeMap<String, usize>,
) -> Result<PackReport, PackError> {
    let fmt = ctx.opts.format;
    let mut total = Tally::default();
    let mut per_split: BTreeMap<Split, Tally> =
        Split::ALL.iter().map(|&s| (s, Tally::default())).collect();
    let mut names: BTreeMap<Split, String> =
        Split::ALL.iter().map(|&s| (s, String::new())).collect();
    let mut manifest = String::new();
    for (n, (item, w)) in ctx.items.iter().zip(ctx.written).enumerate() {
        let r = &item.states.record;
        total.add(&w.counts, &r.dataset, &r.scene_id);
        if let Some(t) = per_split.get_mut(&item.split) {
            t.add(&w.counts, &r.dataset, &r.scene_id);
        }
        if let Some(n) = names.get_mut(&item.split) {
            n.push_str(&item.name);
            n.push('\n');
        }
        let pixels = u64::from(item.label_w) * u64::from(item.label_h);
        let line = PackLine {
            name: &item.name,
            split: item.split,
            dataset: &r.dataset,
            scene_id: &r.scene_id,
            image_id: &r.image_id,
            image: ctx.image_rel(item),
            label: ctx.label_rel(item),
            panoptic: fmt.panoptic_rel(item.split, &item.name),
            shard: ctx.shards.map(|s| s.item_shard(n, item.split)),
            row: ctx.shards.map(|s| s.rows[n].1),
            width: item.label_w,
            height: item.label_h,
            source_width: item.source_w,
            source_height: item.source_h,
            label_source: ctx.source,
            labelled_fraction: crate::stages::round6(
                (pixels - w.counts.0[255]) as f64 / pixels.max(1) as f64,
            ),
            classes: w.counts.0[..255].iter().filter(|&&n| n > 0).count(),
            pose: r.pose.as_ref(),
        };
        manifest.push_str(
            &serde_json::to_string(&line)
                .map_err(|source| PackError::Json { what: "manifest.jsonl", source })?,
        );
        manifest.push('\n');
    }
    for (split, text) in &names {
        write_atomic(&dir.join(format!("splits/{}.txt", split.name())), text.as_bytes())?;
    }
    write_atomic(&dir.join("manifest.jsonl"), manifest.as_bytes())?;
    let classes = if fmt == PackFormat::CocoPanoptic {
        json_bytes("classes.json", &panoptic::pack_classes(ctx.vocab, ctx.stuff))?
    } else {
        crate::stages::export::classes_json(ctx.vocab)
            .map_err(|source| PackError::Json { what: "classes.json", source })?
    };
    write_atomic(&dir.join("classes.json"), &classes)?;
    let stats = StatsFile {
        label_source: ctx.source,
        ignore_index: 255,
        total: total.summary(ctx.vocab),
        splits: per_split.iter().map(|(s, t)| (s.name(), t.summary(ctx.vocab))).collect(),
        left_out: left_out.clone(),
    };
    write_atomic(&dir.join("stats.json"), &json_bytes("stats.json", &stats)?)?;
    layout::write_format_index(dir, ctx)?;
    let fingerprint = hash_canonical(config)
        .map_err(|source| PackError::Json { what: "the configuration", source })?;
    let card = card::card(ctx, &stats.total, &stats.splits, left_out, &fingerprint);
    let confirm =
        ctx.shards.filter(|_| ctx.opts.license.is_none()).map(|_| card::licence_note(ctx));
    write_atomic(&dir.join("README.md"), card.as_bytes())?;
    let marker = format!("curate {} pack\n", crate::store::TOOL_VERSION);
    write_atomic(&dir.join(PACK_MARKER), marker.as_bytes())?;
    Ok(PackReport {
        to: ctx.opts.to.clone(),
        items: stats.splits.iter().map(|(k, s)| (*k, s.items)).collect(),
        scenes: stats.splits.iter().map(|(k, s)| (*k, s.scenes)).collect(),
        left_out: left_out.clone(),
        label_source: ctx.source,
        shards: ctx
            .shards
            .map(|s| s.splits.iter().map(|(k, v)| (k.name(), v.len())).collect())
            .unwrap_or_default(),
        confirm,
        point_clouds: 0,
        point_clouds_missing: 0,
    })
}
