//! Content hashes: of bytes, of files (streamed, or remembered with the file's size and
//! mtime), of serialisable values, and a stage run's fingerprint.

use std::collections::BTreeMap;
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{StoreError, TOOL_VERSION, store_err};

/// Hex digest (128 bits) of some bytes.
pub fn hash_bytes(bytes: &[u8]) -> String {
    let h = blake3::hash(bytes);
    h.to_hex()[..32].to_string()
}

/// Fingerprint of a serializable value (its compact JSON: struct order, `BTreeMap` keys).
pub fn hash_json<T: Serialize>(value: &T) -> Result<String, serde_json::Error> {
    Ok(hash_bytes(&serde_json::to_vec(value)?))
}

/// Fingerprint of a serializable value in canonical form: through a JSON value, so object
/// keys are sorted whatever the field order of the type (typed parameters hash like the
/// same JSON written by hand).
pub fn hash_canonical<T: Serialize>(value: &T) -> Result<String, serde_json::Error> {
    hash_json(&serde_json::to_value(value)?)
}

/// Hashes a file's content, streaming.
pub fn hash_file(path: &Path) -> Result<String, StoreError> {
    let mut file = fs::File::open(path).map_err(store_err("opening", path))?;
    let mut hasher = blake3::Hasher::new();
    io::copy(&mut file, &mut hasher).map_err(store_err("reading", path))?;
    Ok(hasher.finalize().to_hex()[..32].to_string())
}

/// Size and modification time of a file, the cheap change detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileStamp {
    /// Bytes.
    pub size: u64,
    /// Modification time, nanoseconds since the epoch.
    pub mtime_ns: i128,
}

impl FileStamp {
    /// Reads the stamp of `path`.
    pub fn of(path: &Path) -> Result<Self, StoreError> {
        let meta = fs::metadata(path).map_err(store_err("reading metadata of", path))?;
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_nanos() as i128)
            .unwrap_or(0);
        Ok(Self { size: meta.len(), mtime_ns })
    }
}

/// A content hash remembered with the stamp it was computed at.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StampedHash {
    /// The file.
    pub path: PathBuf,
    /// Its stamp when hashed.
    pub stamp: FileStamp,
    /// Its content hash.
    pub hash: String,
}

/// Returns the content hash of `path`, reusing `cached` when size and mtime are unchanged.
pub fn stamped_hash(path: &Path, cached: Option<&StampedHash>) -> Result<StampedHash, StoreError> {
    let stamp = FileStamp::of(path)?;
    if let Some(c) = cached
        && c.stamp == stamp
        && c.path == path
    {
        return Ok(c.clone());
    }
    Ok(StampedHash { path: path.to_path_buf(), stamp, hash: hash_file(path)? })
}

/// Fingerprint of a stage run from its name, parameter fingerprint and inputs.
pub fn stage_fingerprint(stage: &str, params: &str, inputs: &BTreeMap<String, String>) -> String {
    // Strings and a map of strings always serialise.
    let text = serde_json::json!([stage, TOOL_VERSION, params, inputs]).to_string();
    hash_bytes(text.as_bytes())
}
