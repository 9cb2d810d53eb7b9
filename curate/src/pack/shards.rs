//! `--format hf --shards parquet`: the pack's rows as the Hugging Face Hub's parquet shards,
//! `data/{split}-NNNNN-of-NNNNN.parquet`, with the image and the label embedded as bytes
//! (the `datasets` `Image` feature) and each shard under a size limit, rows never split.
//!
//! What `datasets` reads, and so what is written (datasets 5.2.0): an `Image` column is the
//! arrow type `struct<bytes: binary, path: string>` (`features/image.py`, `pa_type`); the
//! schema's `huggingface` metadata key holds `{"info": {"features": ...}}` (`features.py`,
//! `Features.arrow_schema`), and `Features.from_arrow_schema` takes a declared feature only
//! where its arrow field equals the file's, so the columns are nullable (parquet OPTIONAL)
//! with `binary` for the bytes and UTF-8 `string` for the rest. The shard names and the
//! 500 MB default are `push_to_hub`'s (`arrow_dataset.py`: `{split}-{index:05d}-of-
//! {num_shards:05d}.parquet`, `config.MAX_SHARD_SIZE = "500MB"`, 10^6 bytes a MB), the
//! 100 MB row groups `config.MAX_ROW_GROUP_SIZE`.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::basic::{LogicalType, Repetition, Type as PhysicalType};
use parquet::data_type::{ByteArray, ByteArrayType};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;
use rayon::prelude::*;

use super::split::Split;
use super::{Item, PackError, Written};
use crate::store::StoreError;

/// How an `hf` pack stores its rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Shards {
    /// Parquet shards under `data/`, images and labels embedded.
    Parquet,
}

impl std::str::FromStr for Shards {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "parquet" => Ok(Shards::Parquet),
            _ => Err(format!("`{s}`: expected parquet")),
        }
    }
}

/// The default shard size limit: `datasets`' `MAX_SHARD_SIZE`, "500MB".
pub const DEFAULT_SHARD_BYTES: u64 = 500_000_000;

/// The row group size limit: `datasets`' `MAX_ROW_GROUP_SIZE`, "100MB".
const ROW_GROUP_BYTES: u64 = 100_000_000;

/// `--shard-size`: bytes, or a number with KB/MB/GB (powers of 1000, as `datasets`'
/// `convert_file_size_to_int`) or KiB/MiB/GiB.
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let split = t.find(|c: char| !c.is_ascii_digit()).unwrap_or(t.len());
    let (digits, unit) = t.split_at(split);
    let n: u64 = digits.parse().map_err(|_| format!("`{s}`: expected a size such as 500MB"))?;
    let mult: u64 = match unit.trim().to_ascii_uppercase().as_str() {
        "" | "B" => 1,
        "KB" => 1_000,
        "MB" => 1_000_000,
        "GB" => 1_000_000_000,
        "KIB" => 1 << 10,
        "MIB" => 1 << 20,
        "GIB" => 1 << 30,
        _ => return Err(format!("`{s}`: unknown unit; use B, KB, MB, GB, KiB, MiB or GiB")),
    };
    n.checked_mul(mult).filter(|&b| b > 0).ok_or_else(|| format!("`{s}`: out of range"))
}

/// A column of the shards: its name and whether it is an `Image` (else a string).
const COLUMNS: [(&str, bool); 6] = [
    ("image", true),
    ("label", true),
    ("dataset", false),
    ("scene_id", false),
    ("image_id", false),
    ("pose", false),
];

/// Leaf columns: an image is two (`bytes`, `path`).
const LEAVES: u64 = 8;

/// The `dataset_info.features` of the card, in column order (YAML, two-space indented under
/// `dataset_info:`).
pub(super) fn yaml_features() -> String {
    let mut s = String::from("  features:\n");
    for (name, image) in COLUMNS {
        let dtype = if image { "image" } else { "string" };
        s.push_str(&format!("  - name: {name}\n    dtype: {dtype}\n"));
    }
    s
}

/// The value of the schema's `huggingface` key, as `Features.arrow_schema` writes it.
fn hf_metadata() -> String {
    let features: Vec<String> = COLUMNS
        .iter()
        .map(|(name, image)| {
            let f = if *image {
                r#"{"_type": "Image"}"#
            } else {
                r#"{"dtype": "string", "_type": "Value"}"#
            };
            format!("\"{name}\": {f}")
        })
        .collect();
    format!(r#"{{"info": {{"features": {{{}}}}}}}"#, features.join(", "))
}

fn schema() -> Result<Type, parquet::errors::ParquetError> {
    let leaf = |name: &str, string: bool| {
        Type::primitive_type_builder(name, PhysicalType::BYTE_ARRAY)
            .with_repetition(Repetition::OPTIONAL)
            .with_logical_type(string.then_some(LogicalType::String))
            .build()
            .map(Arc::new)
    };
    let mut fields = Vec::new();
    for (name, image) in COLUMNS {
        fields.push(if image {
            Arc::new(
                Type::group_type_builder(name)
                    .with_repetition(Repetition::OPTIONAL)
                    .with_fields(vec![leaf("bytes", false)?, leaf("path", true)?])
                    .build()?,
            )
        } else {
            leaf(name, true)?
        });
    }
    Type::group_type_builder("schema").with_fields(fields).build()
}

fn properties() -> WriterProperties {
    WriterProperties::builder()
        // Images are compressed already, and no codec keeps the build small.
        .set_dictionary_enabled(false)
        // Min/max of image bytes are no use to anyone and would be the largest metadata.
        .set_statistics_enabled(EnabledStatistics::None)
        .set_key_value_metadata(Some(vec![KeyValue::new("huggingface".into(), hf_metadata())]))
        .build()
}

/// One row: the embedded files and the metadata columns.
pub(super) struct Row {
    pub image: Vec<u8>,
    pub image_path: String,
    pub label: Vec<u8>,
    pub label_path: String,
    pub dataset: String,
    pub scene_id: String,
    pub image_id: String,
    pub pose: String,
}

/// Bytes a value may add to a file beyond its own: its length prefix, and a page header
/// and offset-index entry (a value of a megabyte is a page of its own).
const VALUE_OVERHEAD: u64 = 96;
/// The footer's fixed part (schema, `huggingface` metadata, version) and, per row group,
/// each leaf column's chunk metadata.
const FOOTER_BASE: u64 = 8192;
const CHUNK_META: u64 = 256;

impl Row {
    fn values(&self) -> [&[u8]; 8] {
        [
            &self.image,
            self.image_path.as_bytes(),
            &self.label,
            self.label_path.as_bytes(),
            self.dataset.as_bytes(),
            self.scene_id.as_bytes(),
            self.image_id.as_bytes(),
            self.pose.as_bytes(),
        ]
    }

    /// An upper bound of the bytes the row adds to a shard.
    fn cost(&self) -> u64 {
        self.values().iter().map(|v| v.len() as u64 + VALUE_OVERHEAD).sum()
    }
}

/// One finished shard.
#[derive(Debug, Clone)]
pub(super) struct Shard {
    /// Rows.
    pub rows: usize,
    /// File size.
    pub bytes: u64,
}

/// The shards of the pack: per split, in order; and where each item's row is.
#[derive(Debug, Default)]
pub(super) struct ShardLayout {
    pub splits: std::collections::BTreeMap<Split, Vec<Shard>>,
    /// Per item (in the pack's item order): shard index and row in it.
    pub rows: Vec<(usize, usize)>,
}

impl ShardLayout {
    /// The shard's path in the pack: `data/train-00000-of-00003.parquet`.
    pub fn shard_rel(split: Split, index: usize, count: usize) -> String {
        format!("data/{}-{index:05}-of-{count:05}.parquet", split_name(split))
    }

    /// Where an item's row is: its shard's path.
    pub fn item_shard(&self, n: usize, split: Split) -> String {
        let count = self.splits.get(&split).map_or(0, Vec::len);
        Self::shard_rel(split, self.rows[n].0, count)
    }

    /// The sum of the shard sizes.
    pub fn bytes(&self) -> u64 {
        self.splits.values().flatten().map(|s| s.bytes).sum()
    }
}

/// The split's name on the Hub (`validation`, as `datasets` names it).
pub(super) fn split_name(split: Split) -> &'static str {
    match split {
        Split::Train => "train",
        Split::Val => "validation",
    }
}

fn parquet_err(path: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> PackError + '_ {
    move |source| PackError::Parquet { path: path.to_path_buf(), source }
}

/// The shard being written.
struct Open {
    writer: SerializedFileWriter<BufWriter<File>>,
    path: PathBuf,
    rows: usize,
    row_groups: u64,
}

/// The shards of one split, written row by row in order; named with their count at the end.
struct SplitWriter<'a> {
    dir: &'a Path,
    split: Split,
    limit: u64,
    schema: Arc<Type>,
    props: Arc<WriterProperties>,
    open: Option<Open>,
    pending: Vec<Row>,
    pending_bytes: u64,
    done: Vec<(PathBuf, Shard)>,
}

impl<'a> SplitWriter<'a> {
    fn new(dir: &'a Path, split: Split, limit: u64) -> Result<Self, PackError> {
        let path = dir.join("data");
        let schema = Arc::new(schema().map_err(parquet_err(&path))?);
        std::fs::create_dir_all(&path).map_err(|source| StoreError {
            action: "creating directory",
            path,
            source,
        })?;
        Ok(SplitWriter {
            dir,
            split,
            limit,
            schema,
            props: Arc::new(properties()),
            open: None,
            pending: Vec::new(),
            pending_bytes: 0,
            done: Vec::new(),
        })
    }

    /// Adds a row; where it went (shard index, row in the shard).
    fn push(&mut self, row: Row, item: &str) -> Result<(usize, usize), PackError> {
        let cost = row.cost();
        if FOOTER_BASE + LEAVES * CHUNK_META + cost > self.limit {
            return Err(PackError::Usage(format!(
                "{item}: its row (image and label) takes {cost} bytes, more than the shard \
                 size limit of {} bytes allows with the file's own metadata; rows are never \
                 split across shards: raise --shard-size",
                self.limit
            )));
        }
        if let Some(open) = &self.open {
            // The pending rows are one row group, the new row possibly another.
            let groups = open.row_groups + 2;
            let used = open.writer.bytes_written() as u64 + self.pending_bytes;
            if used + cost + FOOTER_BASE + groups * LEAVES * CHUNK_META > self.limit {
                self.close()?;
            }
        }
        if self.pending_bytes + cost > ROW_GROUP_BYTES {
            self.flush_group()?;
        }
        let open = match &mut self.open {
            Some(o) => o,
            None => {
                let path = self.dir.join(format!(
                    "data/.{}-{:05}.partial",
                    split_name(self.split),
                    self.done.len()
                ));
                let file = File::create(&path).map_err(|source| StoreError {
                    action: "creating",
                    path: path.clone(),
                    source,
                })?;
                let writer = SerializedFileWriter::new(
                    BufWriter::new(file),
                    self.schema.clone(),
                    self.props.clone(),
                )
                .map_err(parquet_err(&path))?;
                self.open.insert(Open { writer, path, rows: 0, row_groups: 0 })
            }
        };
        let at = (self.done.len(), open.rows);
        open.rows += 1;
        self.pending_bytes += cost;
        self.pending.push(row);
        Ok(at)
    }

    /// Writes the pending rows as one row group of the open shard.
    fn flush_group(&mut self) -> Result<(), PackError> {
        let Some(open) = &mut self.open else { return Ok(()) };
        if self.pending.is_empty() {
            return Ok(());
        }
        let path = open.path.clone();
        let err = || parquet_err(&path);
        let mut group = open.writer.next_row_group().map_err(err())?;
        let mut leaf = 0;
        while let Some(mut col) = group.next_column().map_err(err())? {
            // An image's leaves sit under an optional group: defined at level 2.
            let def = [if leaf < 4 { 2i16 } else { 1 }];
            for row in &self.pending {
                let v = [ByteArray::from(row.values()[leaf].to_vec())];
                // One value per call: the writer checks the page size after each call, so
                // pages stay near its 1 MiB limit instead of holding a whole row group.
                col.typed::<ByteArrayType>().write_batch(&v, Some(&def), None).map_err(err())?;
            }
            col.close().map_err(err())?;
            leaf += 1;
        }
        group.close().map_err(err())?;
        open.row_groups += 1;
        self.pending.clear();
        self.pending_bytes = 0;
        Ok(())
    }

    /// Finishes the open shard.
    fn close(&mut self) -> Result<(), PackError> {
        self.flush_group()?;
        let Some(open) = self.open.take() else { return Ok(()) };
        let rows = open.rows;
        let path = open.path;
        open.writer.close().map_err(parquet_err(&path))?;
        let bytes = std::fs::metadata(&path)
            .map_err(|source| StoreError { action: "reading", path: path.clone(), source })?
            .len();
        if bytes > self.limit {
            // The bound of `Row::cost` and the footer is wrong: a bug, not the user's.
            return Err(PackError::Usage(format!(
                "internal: shard {} came out at {bytes} bytes, over the limit of {} bytes; \
                 please report this, and pack with a smaller --shard-size meanwhile",
                path.display(),
                self.limit
            )));
        }
        self.done.push((path, Shard { rows, bytes }));
        Ok(())
    }

    /// Closes the last shard and gives every shard its final name.
    fn finish(mut self) -> Result<Vec<Shard>, PackError> {
        self.close()?;
        let count = self.done.len();
        let mut out = Vec::new();
        for (n, (tmp, shard)) in self.done.into_iter().enumerate() {
            let to = self.dir.join(ShardLayout::shard_rel(self.split, n, count));
            std::fs::rename(&tmp, &to).map_err(|source| StoreError {
                action: "renaming a shard to",
                path: to.clone(),
                source,
            })?;
            out.push(shard);
        }
        Ok(out)
    }
}

/// Items made at once: enough for every core, few enough to bound the memory they hold.
const BATCH: usize = 32;

/// Writes every item through `make` (its `Written` with the row's bytes embedded) into the
/// shards of its split, train first, in item order; the `Written`s come back in item order.
pub(super) fn write_shards(
    items: &[Item],
    dir: &Path,
    limit: u64,
    make: impl Fn(&Item) -> Result<Written, PackError> + Sync,
) -> Result<(Vec<Written>, ShardLayout), PackError> {
    let mut written: Vec<Option<Written>> = items.iter().map(|_| None).collect();
    let mut layout = ShardLayout { rows: vec![(0, 0); items.len()], ..Default::default() };
    for split in Split::ALL {
        let of_split: Vec<usize> = (0..items.len()).filter(|&n| items[n].split == split).collect();
        if of_split.is_empty() {
            continue;
        }
        let mut writer = SplitWriter::new(dir, split, limit)?;
        for chunk in of_split.chunks(BATCH) {
            let made: Vec<Result<Written, PackError>> =
                chunk.par_iter().map(|&n| make(&items[n])).collect();
            for (&n, w) in chunk.iter().zip(made) {
                let mut w = w?;
                let row = w.row.take().ok_or_else(|| {
                    PackError::Usage(format!("internal: {} has no row to shard", items[n].key()))
                })?;
                layout.rows[n] = writer.push(row, &items[n].key())?;
                written[n] = Some(w);
            }
        }
        layout.splits.insert(split, writer.finish()?);
    }
    let written = written
        .into_iter()
        .zip(items)
        .map(|(w, i)| {
            w.ok_or_else(|| PackError::Usage(format!("internal: {} was not written", i.key())))
        })
        .collect::<Result<_, _>>()?;
    Ok((written, layout))
}

#[cfg(test)]
mod tests;
