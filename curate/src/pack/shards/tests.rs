//! Tests of the parquet shards: the written files read back with the parquet reader.

use parquet::file::reader::{FileReader, SerializedFileReader};

use super::*;

fn row(n: usize, size: usize) -> Row {
    Row {
        image: (0..size).map(|i| (i * 31 + n) as u8).collect(),
        image_path: format!("images/item{n}.jpg"),
        label: vec![n as u8; size / 3],
        label_path: format!("labels/item{n}.png"),
        dataset: "synth".into(),
        scene_id: format!("scene_{}", n / 4),
        image_id: format!("pano_{n}"),
        pose: String::new(),
    }
}

#[test]
fn sizes_parse_as_datasets_reads_them() {
    assert_eq!(parse_size("500MB"), Ok(500_000_000));
    assert_eq!(parse_size("2 MiB"), Ok(2 << 20));
    assert_eq!(parse_size("1234"), Ok(1234));
    assert!(parse_size("0").is_err() && parse_size("5XB").is_err() && parse_size("MB").is_err());
}

#[test]
fn shards_stay_under_the_limit_and_hold_every_row_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let limit = 1_000_000;
    let mut w = SplitWriter::new(dir.path(), Split::Train, limit).unwrap();
    let mut at = Vec::new();
    // Rows from a few bytes to 360 kB, and one of 800 kB (pages of 1 MiB at most).
    let sizes: Vec<usize> =
        (0..40).map(|n| if n == 7 { 600_000 } else { 10 + n * 7_001 }).collect();
    for (n, &s) in sizes.iter().enumerate() {
        at.push(w.push(row(n, s), "item").unwrap());
    }
    let shards = w.finish().unwrap();
    assert!(shards.len() > 3, "{shards:?}");
    let mut seen = 0;
    for (i, s) in shards.iter().enumerate() {
        let rel = ShardLayout::shard_rel(Split::Train, i, shards.len());
        let path = dir.path().join(&rel);
        let len = std::fs::metadata(&path).unwrap().len();
        assert!(len <= limit && len == s.bytes, "{rel}: {len}");
        let r = SerializedFileReader::new(File::open(&path).unwrap()).unwrap();
        let meta = r.metadata().file_metadata();
        assert_eq!(meta.num_rows() as usize, s.rows);
        let kv = meta.key_value_metadata().unwrap();
        assert_eq!(kv[0].key, "huggingface");
        assert!(kv[0].value.as_deref().unwrap().contains(r#""image": {"_type": "Image"}"#));
        // Rows in order: row r of shard i is item seen + r.
        for (r, (shard, in_shard)) in at.iter().enumerate().skip(seen).take(s.rows) {
            assert_eq!((*shard, *in_shard), (i, r - seen));
        }
        seen += s.rows;
    }
    assert_eq!(seen, sizes.len());
    assert!(
        !std::fs::read_dir(dir.path().join("data"))
            .unwrap()
            .any(|e| { e.unwrap().file_name().to_string_lossy().ends_with(".partial") })
    );
    // A row that cannot fit is refused, naming the item.
    let mut w = SplitWriter::new(dir.path(), Split::Val, 100_000).unwrap();
    let e = w.push(row(0, 200_000), "synth/s/p").unwrap_err().to_string();
    assert!(e.contains("synth/s/p") && e.contains("--shard-size"), "{e}");
}

#[test]
fn the_cost_bound_is_close_to_what_is_written() {
    // Close, so that shards are not cut much below the limit.
    let dir = tempfile::tempdir().unwrap();
    let mut w = SplitWriter::new(dir.path(), Split::Train, 50_000_000).unwrap();
    let rows: Vec<Row> = (0..20).map(|n| row(n, 1_500_000)).collect();
    let bound: u64 = rows.iter().map(Row::cost).sum();
    for r in rows {
        w.push(r, "item").unwrap();
    }
    let shards = w.finish().unwrap();
    assert_eq!(shards.len(), 1);
    assert!(shards[0].bytes <= bound + FOOTER_BASE && shards[0].bytes + 20_000 > bound);
}
