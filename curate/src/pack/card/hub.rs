//! What the Hugging Face Hub reads of a parquet pack's card: the YAML block, and the
//! licence the packer has to confirm.

use std::collections::BTreeMap;
use std::fmt::Write;

use crate::pack::layout::IndexCtx;
use crate::pack::shards::ShardLayout;
use crate::pack::split::Split;
use crate::pack::stats::SplitStats;

/// The source datasets of the pack, in name order.
pub(super) fn datasets<'a>(ctx: &IndexCtx<'a>) -> Vec<&'a str> {
    let set: std::collections::BTreeSet<&str> =
        ctx.items.iter().map(|i| i.states.record.dataset.as_str()).collect();
    set.into_iter().collect()
}

/// Why the licence is `other`: curate records no dataset's terms.
pub(super) fn licence_text(ctx: &IndexCtx<'_>) -> String {
    format!(
        "The card's `license` is `other` because curate records no licence for its source \
         datasets ({}): the labels are derived from their panoramas, which each dataset \
         publishes under its own terms (several of them for research use only). Check those \
         terms, then pack again with `--license ID` (a Hub licence identifier), or set \
         `license` in the YAML block above (an identifier, or `other` with `license_name` and \
         `license_link`) before publishing this dataset.",
        datasets(ctx).join(", ")
    )
}

/// The line `curate pack` prints: what the user must confirm.
pub(in crate::pack) fn licence_note(ctx: &IndexCtx<'_>) -> String {
    format!(
        "licence not confirmed: README.md says `license: other`, as curate records no licence \
         for {}; check the source datasets' terms and pack with --license ID, or set it in the \
         card, before publishing",
        datasets(ctx).join(", ")
    )
}

/// A YAML string (JSON's double-quoted strings are YAML's too).
fn yaml_str(v: &str) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| format!("\"{}\"", v.escape_default()))
}

/// The YAML block the Hub and `datasets` read: licence, task, features, splits, the
/// `default` config naming the shards of each split, and the classes.
pub(super) fn front_matter(
    ctx: &IndexCtx<'_>,
    shards: &ShardLayout,
    splits: &BTreeMap<&'static str, SplitStats>,
) -> String {
    let mut s = String::from("---\n");
    match ctx.opts.license.as_deref() {
        Some(id) => {
            let _ = writeln!(s, "license: {id}");
        }
        None => {
            let _ = writeln!(s, "# Not confirmed: see Licence below. Set it before publishing.");
            let _ = writeln!(s, "license: other");
        }
    }
    let _ = writeln!(s, "task_categories:\n- image-segmentation");
    let _ = writeln!(s, "tags:\n- panorama\n- equirectangular\n- indoor\n- pseudo-labels");
    let _ = writeln!(s, "dataset_info:");
    s.push_str(&crate::pack::shards::yaml_features());
    let present: Vec<Split> =
        Split::ALL.into_iter().filter(|sp| shards.splits.contains_key(sp)).collect();
    let _ = writeln!(s, "  splits:");
    for sp in &present {
        let n = splits.get(sp.name()).map_or(0, |st| st.items);
        let _ = writeln!(
            s,
            "  - name: {}\n    num_examples: {n}",
            crate::pack::shards::split_name(*sp)
        );
    }
    let _ = writeln!(s, "  download_size: {}", shards.bytes());
    let _ = writeln!(s, "configs:\n- config_name: default\n  data_files:");
    for sp in &present {
        let name = crate::pack::shards::split_name(*sp);
        let _ = writeln!(s, "  - split: {name}\n    path: data/{name}-*");
    }
    // transformers' `id2label`, and each class's colour (`classes.json`'s), by id.
    let _ = writeln!(s, "id2label:");
    for (id, name) in ctx.vocab.names().iter().enumerate() {
        let _ = writeln!(s, "  \"{id}\": {}", yaml_str(name));
    }
    let _ = writeln!(s, "id2color:");
    for id in 0..ctx.vocab.len() {
        let [r, g, b] = crate::stages::export::class_color(id);
        let _ = writeln!(s, "  \"{id}\": [{r}, {g}, {b}]");
    }
    let _ = writeln!(s, "ignore_index: 255");
    s.push_str("---\n\n");
    s
}
