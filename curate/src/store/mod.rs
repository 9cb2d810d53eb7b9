//! The artifact store (README, "The work directory"): content hashes and fingerprints
//! (`hash`), atomic files (`atomic`), the `stage.json` record (`record`), the writer that
//! builds a stage's result beside the previous one and swaps it in (`writer`), and safe path
//! components (here).

use std::io;
use std::path::{Path, PathBuf};

mod atomic;
mod hash;
mod record;
mod typed;
mod writer;

pub use atomic::{remove_leftover_tmp, remove_leftover_tmp_of, write_atomic};
pub use hash::{
    StampedHash, hash_bytes, hash_canonical, hash_file, hash_json, stage_fingerprint, stamped_hash,
};
pub use record::{FileEntry, Place, StageRecord, StageStatus, Timings};
pub use typed::{RecordDecl, RecordError, Recorded};
pub use writer::{PutError, StageWriter, recover_item_dir, remove_leftover_staging};

/// The tool version written into every record.
pub const TOOL_VERSION: &str = env!("CARGO_PKG_VERSION");

/// File name of a stage's record.
pub const STAGE_RECORD: &str = "stage.json";

/// An I/O failure while reading or writing the store, naming the file.
#[derive(Debug, thiserror::Error)]
#[error("{action} {path}: {source}")]
pub struct StoreError {
    /// What was being done.
    pub action: &'static str,
    /// The file or directory.
    pub path: PathBuf,
    /// The OS error.
    pub source: io::Error,
}

impl StoreError {
    /// True when the disk (or quota) is full: no later item can succeed either.
    pub fn is_disk_full(&self) -> bool {
        is_disk_full(&self.source)
    }
}

/// True for "no space left on device" and quota errors.
pub fn is_disk_full(err: &io::Error) -> bool {
    matches!(err.kind(), io::ErrorKind::StorageFull | io::ErrorKind::QuotaExceeded)
        || err.raw_os_error() == Some(28)
}

pub(crate) fn store_err<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(io::Error) -> StoreError + 'a {
    move |source| StoreError { action, path: path.to_path_buf(), source }
}

/// Whether a non-ASCII character can stand in a path component and a URL as it is: every
/// script's letters, marks, digits and symbols can; control, space and invisible format
/// characters (zero-width, bidirectional controls, byte-order mark) cannot.
fn keeps_non_ascii(c: char) -> bool {
    !(c.is_control()
        || c.is_whitespace()
        || matches!(c, '\u{200b}'..='\u{200f}' | '\u{202a}'..='\u{202e}' | '\u{2060}'..='\u{2069}' | '\u{feff}' | '\u{fff9}'..='\u{fffb}'))
}

/// Makes a dataset, scene or image name safe as one path component (and in a URL):
/// ASCII characters outside `[A-Za-z0-9._-]` become `_` (so every name that was safe
/// before stays the same), letters of every other script are kept as they are; a
/// non-ASCII character that cannot be kept becomes `_` and the name gets a hash of the
/// original, so distinct names stay distinct. Names that are empty or start with `.` are
/// prefixed, and names over 120 bytes are cut (at a character) and hashed.
pub fn sanitize_component(name: &str) -> String {
    let mut lossy_non_ascii = false;
    let mut s: String = name
        .chars()
        .map(|c| {
            let safe_ascii = c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
            if safe_ascii || (!c.is_ascii() && keeps_non_ascii(c)) {
                c
            } else {
                lossy_non_ascii |= !c.is_ascii();
                '_'
            }
        })
        .collect();
    if s.is_empty() || s.starts_with('.') {
        s.insert(0, '_');
    }
    if s.len() > 120 || lossy_non_ascii {
        let h = hash_bytes(name.as_bytes());
        let mut cut = s.len().min(100);
        while !s.is_char_boundary(cut) {
            cut -= 1;
        }
        s.truncate(cut);
        s.push('-');
        s.push_str(&h[..12]);
    }
    s
}

#[cfg(test)]
mod tests;
