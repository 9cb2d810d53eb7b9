//! The dataset card (`README.md` of a pack): where the data came from, how it was made, the
//! label encoding, the split rule (so a user can recompute it), the classes, and how each
//! framework loads the pack with its own code.

use std::collections::BTreeMap;
use std::fmt::Write;

use super::layout::{IndexCtx, PackFormat};
use super::split::Split;
use super::stats::SplitStats;
use crate::stages::export::LabelSource;
pub(super) use hub::licence_note;
use hub::{datasets, front_matter, licence_text};
use loading::{label_studio_setup, loading, loading_parquet};

mod hub;
mod loading;

fn pct(x: f64) -> String {
    format!("{:.2}%", 100.0 * x)
}

/// The card's Markdown.
pub(super) fn card(
    ctx: &IndexCtx<'_>,
    total: &SplitStats,
    splits: &BTreeMap<&'static str, SplitStats>,
    left_out: &BTreeMap<String, usize>,
    config_fingerprint: &str,
) -> String {
    let fmt = ctx.opts.format;
    let mut s = String::new();
    if let Some(shards) = ctx.shards {
        s.push_str(&front_matter(ctx, shards, splits));
    }
    let title = if ctx.shards.is_some() { "hf, parquet shards" } else { fmt.name() };
    let _ = writeln!(s, "# curate pack ({title})\n");
    let _ = writeln!(
        s,
        "Semantic pseudo-labels of indoor 360° equirectangular panoramas, made by `curate` {} \
         (the PanoSeg3R curation pipeline: PanSt3R crop labels matched onto SAM3 masks, \
         optionally checked by a VLM verifier; which map this pack holds is said below). Packed on {} (the only date in this pack: its data files carry none). \
         Every path inside is relative: the folder can be moved or copied to another machine.\n",
        crate::store::TOOL_VERSION,
        &crate::timefmt::iso_utc(crate::timefmt::now_unix_ms())[..10],
    );

    sources(&mut s, ctx);
    if ctx.shards.is_some() {
        licence(&mut s, ctx);
    }
    how_made(&mut s, ctx, left_out, config_fingerprint);
    labels(&mut s, ctx, total);
    split(&mut s, ctx, splits);
    classes(&mut s, ctx, total);
    let _ = writeln!(s, "\n## Loading\n");
    match ctx.shards {
        Some(shards) => s.push_str(&loading_parquet(ctx, shards)),
        None => s.push_str(&loading(fmt, ctx.vocab.len())),
    }
    if fmt == PackFormat::LabelStudio {
        s.push_str(&label_studio_setup(ctx));
    }
    s
}

/// Where the panoramas came from: per dataset its scenes, splits and poses.
fn sources(s: &mut String, ctx: &IndexCtx<'_>) {
    let fmt = ctx.opts.format;
    let _ = writeln!(s, "## Sources\n");
    let _ = writeln!(s, "| dataset | scenes | panoramas | train | val | with pose |");
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    let mut by_ds: BTreeMap<&str, (std::collections::BTreeSet<&str>, usize, usize, usize, usize)> =
        BTreeMap::new();
    for item in ctx.items {
        let r = &item.states.record;
        let e = by_ds.entry(&r.dataset).or_default();
        e.0.insert(&r.scene_id);
        e.1 += 1;
        match item.split {
            Split::Train => e.2 += 1,
            Split::Val => e.3 += 1,
        }
        e.4 += usize::from(r.pose.is_some());
    }
    for (ds, (scenes, n, tr, va, posed)) in &by_ds {
        let _ = writeln!(s, "| {ds} | {} | {n} | {tr} | {va} | {posed} |", scenes.len());
    }
    let _ = writeln!(
        s,
        "\nPoses, where the dataset has them (Realsee3D `extrinsics.txt`, camera to world; \
         Stanford2D3D `camera_rt_matrix`, world to camera), are carried as the dataset gives \
         them in `manifest.jsonl` (`pose`: `frame`, `matrix`, `location`, `file`){}. \
         Matterport3D as 360FV has no poses.\n",
        match fmt {
            PackFormat::Hf =>
                " and in each `metadata.jsonl` (`pose`, JSON text, empty without one)",
            PackFormat::CocoPanoptic => " and in each image entry of the panoptic JSON",
            PackFormat::Mmseg | PackFormat::Voc | PackFormat::LabelStudio => "",
        }
    );
}

/// The licence section of a parquet pack (the Hub wants one).
fn licence(s: &mut String, ctx: &IndexCtx<'_>) {
    match ctx.opts.license.as_deref() {
        Some(id) => {
            let _ = writeln!(
                s,
                "## Licence\n\n`{id}`, as set with `curate pack --license {id}` by whoever packed \
                 it, after checking the terms of the source datasets ({}): the labels are \
                 derived from their panoramas.\n",
                datasets(ctx).join(", ")
            );
        }
        None => {
            let _ = writeln!(s, "## Licence\n\n**Not confirmed.** {}\n", licence_text(ctx));
        }
    }
}

/// The tool, the configuration, the map, what was left out and what the verifier did.
fn how_made(
    s: &mut String,
    ctx: &IndexCtx<'_>,
    left_out: &BTreeMap<String, usize>,
    config_fingerprint: &str,
) {
    let _ = writeln!(s, "## How it was made\n");
    let _ = writeln!(s, "- curate version: {}", crate::store::TOOL_VERSION);
    let _ = writeln!(
        s,
        "- configuration fingerprint: `{config_fingerprint}` (blake3 of the canonical JSON of the \
         work directory's effective configuration)"
    );
    let _ = writeln!(
        s,
        "- labels: the `{}` map ({})",
        ctx.source,
        match ctx.source {
            LabelSource::Verified => "SAM3 masks with matched PanSt3R labels, after the verifier",
            LabelSource::Consensus => {
                "SAM3 masks with matched PanSt3R labels, checked across the scene's panoramas \
                 through depth and poses (consensus)"
            }
            LabelSource::Matched => "SAM3 masks with matched PanSt3R labels, before any verifier",
            LabelSource::Raw => "PanSt3R crop labels splatted onto the panorama, without SAM3",
        }
    );
    let _ = writeln!(s, "- images: `--images {}`", ctx.opts.images.name());
    let n_left: usize = left_out.values().sum();
    if n_left == 0 {
        let _ = writeln!(s, "- left out: none (every item of the work directory had a fresh map)");
    } else {
        let why: Vec<String> = left_out.iter().map(|(k, n)| format!("{n} × {k}")).collect();
        let _ = writeln!(
            s,
            "- left out: {n_left} panorama(s) whose map is not fresh under this configuration \
             ({}); `curate status` lists them",
            why.join(", ")
        );
    }
    if ctx.source == LabelSource::Verified {
        let mut t = [0u64; 5];
        for v in ctx.written.iter().filter_map(|w| w.verify.as_ref()) {
            for (i, n) in
                [v.labelled, v.kept, v.removed, v.unparsed, v.failed].into_iter().enumerate()
            {
                t[i] += n;
            }
        }
        let _ = writeln!(
            s,
            "- the verifier judged {} labelled masks: kept {}, removed {} (their pixels are 255), \
             unparsed {}, failed {}; `curate audit` shows the removed ones with their crops and replies",
            t[0], t[1], t[2], t[3], t[4]
        );
    }
}

/// The label encoding.
fn labels(s: &mut String, ctx: &IndexCtx<'_>, total: &SplitStats) {
    let fmt = ctx.opts.format;
    let (w, h) = ctx.items.first().map(|i| (i.label_w, i.label_h)).unwrap_or((0, 0));
    let same_size = ctx.items.iter().all(|i| (i.label_w, i.label_h) == (w, h));
    let size =
        if same_size { format!("{w}×{h}") } else { "the source size of each panorama".into() };
    let _ = writeln!(s, "\n## Labels\n");
    let _ = writeln!(
        s,
        "- size: {size}; the images are written at the label size (area filter where resized, \
         the pipeline's own resize)"
    );
    let _ = writeln!(
        s,
        "- semantic PNG: 8-bit grey, value = class id 0..{} in the order of `classes.json` and \
         `id2label.json`; **255 = ignore** (no kept mask covers the pixel). Class 0 is `{}`, a \
         real class: `reduce_zero_label = False`",
        ctx.vocab.len().saturating_sub(1),
        ctx.vocab.name(0)
    );
    if fmt == PackFormat::CocoPanoptic {
        let _ = writeln!(
            s,
            "- panoptic PNG: RGB, segment id = R + 256·G + 65536·B (COCO's `rgb2id`), 0 = void; ids \
             1.. per image in raster order of first appearance; `segments_info` maps each id to \
             its `category_id` (= the class id + 1: COCO's 0 is void) with `area`, `bbox` [x, y, w, h] and `iscrowd` \
             (1 only for thing pixels without an instance). Stuff classes ({}) are one segment \
             per image; every kept SAM3 mask of a thing class is its own segment. The stuff \
             list and its rationale: `configs/vocab/scannetpp_top100_stuff.txt` in curate",
            ctx.vocab
                .names()
                .iter()
                .enumerate()
                .filter(|(id, _)| !ctx.stuff.is_thing(*id))
                .map(|(_, n)| n.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let _ = writeln!(
        s,
        "- unlabelled share: {} of all label pixels; `stats.json` has per class its pixels, \
         the images it appears in and its share of the labelled pixels, per split",
        pct(total.unlabelled_share)
    );
}

/// The split rule, to recompute it, and the splits' sizes.
fn split(s: &mut String, ctx: &IndexCtx<'_>, splits: &BTreeMap<&'static str, SplitStats>) {
    let fmt = ctx.opts.format;
    let _ = writeln!(s, "\n## Split\n");
    let _ = writeln!(
        s,
        "By scene, never by panorama: every panorama of a scene is on the same side. A scene \
         (`dataset`, `scene_id`) is in validation when `(h >> 11) / 2^53 < {}`, where `h` is the \
         first 8 bytes, little-endian, of `blake3(dataset + \"\\0\" + scene_id)` — the hash \
         `curate` shards by. In Python: `(int.from_bytes(blake3.blake3(f\"{{dataset}}\\0{{scene_id}}\".encode()).digest()[:8], \"little\") >> 11) / 2**53 < {}`. \
         `splits/train.txt` and `splits/val.txt` list the item names.\n",
        ctx.opts.val_fraction, ctx.opts.val_fraction
    );
    let _ = writeln!(s, "| split | scenes | panoramas | unlabelled |");
    let _ = writeln!(s, "|---|---|---|---|");
    for (name, st) in splits {
        let _ =
            writeln!(s, "| {name} | {} | {} | {} |", st.scenes, st.items, pct(st.unlabelled_share));
    }
    if splits.get("val").is_some_and(|v| v.items == 0) {
        let _ = writeln!(
            s,
            "\nThe validation split is empty (`--val-fraction {}`).{}",
            ctx.opts.val_fraction,
            match fmt {
                PackFormat::Hf =>
                    " There is no `validation/` folder, so `datasets` returns a `train` split only.",
                PackFormat::Mmseg =>
                    " `img_dir/val` and `ann_dir/val` do not exist: configure no val dataloader.",
                PackFormat::CocoPanoptic =>
                    " `panoptic_val.json` has no images: do not register it (detectron2's loader asserts at least one).",
                PackFormat::Voc => " `ImageSets/Segmentation/val.txt` is empty.",
                PackFormat::LabelStudio => " No task has `split` = `val`.",
            }
        );
    }
}

/// The class table.
fn classes(s: &mut String, ctx: &IndexCtx<'_>, total: &SplitStats) {
    let fmt = ctx.opts.format;
    let _ = writeln!(s, "\n## Classes\n");
    let _ = writeln!(
        s,
        "| id | name |{} share of labelled pixels | images |",
        if fmt == PackFormat::CocoPanoptic { " COCO id | kind |" } else { "" }
    );
    let _ = writeln!(
        s,
        "|---|---|{}---|---|",
        if fmt == PackFormat::CocoPanoptic { "---|---|" } else { "" }
    );
    for c in &total.classes {
        let kind = if fmt == PackFormat::CocoPanoptic {
            let kind = if ctx.stuff.is_thing(c.id) { "thing" } else { "stuff" };
            format!(" {} | {kind} |", super::panoptic::coco_id(c.id))
        } else {
            String::new()
        };
        let _ = writeln!(s, "| {} | {} |{kind} {} | {} |", c.id, c.name, pct(c.share), c.images);
    }
}
