//! Per-shard locks in the work directory: a second process on the same shard (or on an
//! overlapping shard scheme) is refused instead of corrupting it; a lock left by a killed
//! process on this host is recognised as stale and taken over.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// What a lock file says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LockInfo {
    /// Shard index.
    pub index: u32,
    /// Shard count.
    pub count: u32,
    /// Process id.
    pub pid: u32,
    /// Process start time (clock ticks since boot), to tell a reused pid apart.
    pub start_ticks: u64,
    /// Host name.
    pub host: String,
    /// When it was taken, ISO 8601.
    pub since: String,
}

impl LockInfo {
    /// The lock record of this process, taken now.
    fn this_process(index: u32, count: u32) -> Self {
        let pid = std::process::id();
        Self {
            index,
            count,
            pid,
            start_ticks: start_ticks(pid).unwrap_or(0),
            host: hostname(),
            since: crate::timefmt::iso_utc(crate::timefmt::now_unix_ms()),
        }
    }
}

/// A held lock; removed when dropped.
#[derive(Debug)]
pub struct ShardLock {
    path: PathBuf,
}

impl ShardLock {
    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for ShardLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// This host's name.
pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown-host".into())
}

fn start_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Field 22, counted after the parenthesised command name (which may hold spaces).
    let rest = &stat[stat.rfind(')')? + 2..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// Whether the process that wrote `info` still runs (only knowable on the same host).
fn alive(info: &LockInfo) -> Option<bool> {
    if info.host != hostname() {
        return None;
    }
    Some(start_ticks(info.pid).is_some_and(|t| info.start_ticks == 0 || t == info.start_ticks))
}

/// A lock file's holder as far as it can be told: the strict record, else the pid and host
/// found in a torn one, with the shard from the file name (`shard-I-of-N.lock`). `Err` says
/// why nothing could be told.
fn read_lock(path: &Path) -> Result<LockInfo, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    if let Ok(info) = serde_json::from_slice::<LockInfo>(&bytes) {
        return Ok(info);
    }
    let text = String::from_utf8_lossy(&bytes);
    let field = |key: &str| -> Option<String> {
        let at = text.find(&format!("\"{key}\""))? + key.len() + 2;
        let rest = text[at..].trim_start().strip_prefix(':')?.trim_start();
        let value: String = match rest.strip_prefix('"') {
            Some(q) => q.split('"').next().filter(|_| q.contains('"'))?.to_string(),
            None => rest.chars().take_while(char::is_ascii_digit).collect(),
        };
        (!value.is_empty()).then_some(value)
    };
    let name = path.file_stem().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let shard = name.strip_prefix("shard-").and_then(|r| r.split_once("-of-"));
    let (Some(pid), Some(host)) = (field("pid").and_then(|p| p.parse().ok()), field("host")) else {
        let why = if bytes.is_empty() {
            "it is empty".to_string()
        } else {
            "it names no pid and host".into()
        };
        return Err(why);
    };
    Ok(LockInfo {
        index: shard.and_then(|(i, _)| i.parse().ok()).unwrap_or(0),
        count: shard.and_then(|(_, n)| n.parse().ok()).unwrap_or(0),
        pid,
        start_ticks: 0,
        host,
        since: "unknown (the lock file is torn)".into(),
    })
}

/// A lock file that tells nothing, counted as held (it may belong to a run still writing
/// it): the shard from its name.
fn unknown_holder(path: &Path) -> LockInfo {
    let name = path.file_stem().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let shard = name.strip_prefix("shard-").and_then(|r| r.split_once("-of-"));
    LockInfo {
        index: shard.and_then(|(i, _)| i.parse().ok()).unwrap_or(0),
        count: shard.and_then(|(_, n)| n.parse().ok()).unwrap_or(0),
        pid: 0,
        start_ticks: 0,
        host: "an unknown host (the lock file cannot be read)".into(),
        since: "unknown".into(),
    }
}

/// Creates `path` with `bytes` in one step (a complete temporary file hard-linked into
/// place), so no other process ever reads a half-written lock. `Ok(false)` when it exists.
fn create_complete(path: &Path, bytes: &[u8]) -> std::io::Result<bool> {
    let tmp = path.with_file_name(format!(
        ".{}.{}.tmp",
        path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        std::process::id()
    ));
    std::fs::write(&tmp, bytes)?;
    let linked = std::fs::hard_link(&tmp, path);
    let _ = std::fs::remove_file(&tmp);
    match linked {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
        // A file system without hard links: create it exclusively, then write.
        Err(_) => match std::fs::OpenOptions::new().write(true).create_new(true).open(path) {
            Ok(mut f) => f.write_all(bytes).map(|()| true),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
            Err(e) => Err(e),
        },
    }
}

/// A shard's lock file (`shard-I-of-N.lock`), not the manifest's or a review's.
fn is_shard_lock(p: &Path) -> bool {
    p.extension().is_some_and(|e| e == "lock")
        && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("shard-"))
}

/// The lock `curate review apply` holds while it checks and writes decisions.
const REVIEW_LOCK: &str = "review.lock";

/// Refuses when a `review apply` holds `out` (a run would change the masks it checks).
fn check_no_review(out: &Path) -> Result<(), String> {
    let path = locks_dir(out).join(REVIEW_LOCK);
    let held = match read_lock(&path) {
        Ok(h) => h,
        Err(_) if !path.exists() => return Ok(()),
        Err(_) => unknown_holder(&path),
    };
    if alive(&held) == Some(false) {
        let _ = std::fs::remove_file(&path);
        return Ok(());
    }
    Err(format!(
        "`curate review apply` (pid {} on {}) is writing decisions into {}; run again when it has finished. \
         If that process is gone, remove {}",
        held.pid,
        held.host,
        out.display(),
        path.display()
    ))
}

/// Takes `out`'s review lock for `curate review apply`: refused while another review or any
/// run holds the work directory (a run may replace the masks the decisions name).
pub fn acquire_review(out: &Path) -> Result<ShardLock, String> {
    let dir = locks_dir(out);
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    check_no_review(out)?;
    let path = dir.join(REVIEW_LOCK);
    let info = LockInfo::this_process(0, 0);
    let bytes = serde_json::to_vec_pretty(&info)
        .map_err(|e| format!("serialising {}: {e}", path.display()))?;
    if !create_complete(&path, &bytes).map_err(|e| format!("creating {}: {e}", path.display()))? {
        return Err(format!(
            "another `curate review apply` is writing decisions into {}; run again when it has finished. \
             If that process is gone, remove {}",
            out.display(),
            path.display()
        ));
    }
    let lock = ShardLock { path };
    if let Some(&(index, count)) = others_running(out).first() {
        return Err(format!(
            "{} is being processed by a run (shard {index}/{count}); apply the decisions when it has finished \
             (a run may replace the masks they name)",
            out.display()
        ));
    }
    Ok(lock)
}

fn locks_dir(out: &Path) -> PathBuf {
    out.join("locks")
}

/// The shards other processes hold on `out` right now (`index`, `count`), not counting
/// this process's own; a lock whose process is known to be gone does not count, one from
/// another host does (it may be running).
pub fn others_running(out: &Path) -> Vec<(u32, u32)> {
    let me = std::process::id();
    let mut v = Vec::new();
    for entry in std::fs::read_dir(locks_dir(out)).into_iter().flatten().flatten() {
        let p = entry.path();
        if !is_shard_lock(&p) {
            continue;
        }
        let info = match read_lock(&p) {
            Ok(info) => info,
            Err(_) if !p.exists() => continue,
            Err(_) => unknown_holder(&p),
        };
        let mine = info.pid == me && info.host == hostname();
        if !mine && alive(&info) != Some(false) {
            v.push((info.index, info.count));
        }
    }
    v
}

/// Takes the lock of shard `index/count` of `out`.
pub fn acquire(out: &Path, index: u32, count: u32) -> Result<ShardLock, String> {
    let dir = locks_dir(out);
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    check_no_review(out)?;
    // Another shard count in use at the same time would process items twice.
    for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
        let p = entry.path();
        if !is_shard_lock(&p) {
            continue;
        }
        let other = match read_lock(&p) {
            Ok(info) => info,
            Err(_) if !p.exists() => continue,
            Err(_) => unknown_holder(&p),
        };
        if other.count != count && alive(&other) != Some(false) {
            return Err(format!(
                "{} is being processed as shard {}/{} by pid {} on {} (since {}); a run with {} shards would process items twice. \
                 Wait for it, or remove {} if that process is gone",
                out.display(),
                other.index,
                other.count,
                other.pid,
                other.host,
                other.since,
                count,
                p.display()
            ));
        }
    }
    let path = dir.join(format!("shard-{index}-of-{count}.lock"));
    let info = LockInfo::this_process(index, count);
    let bytes = serde_json::to_vec_pretty(&info)
        .map_err(|e| format!("serialising {}: {e}", path.display()))?;
    for _ in 0..2 {
        match create_complete(&path, &bytes) {
            Ok(true) => {
                let lock = ShardLock { path };
                // A review that started at the same moment: one of the two gives way.
                check_no_review(out)?;
                return Ok(lock);
            }
            Ok(false) => match read_lock(&path) {
                Ok(h) if alive(&h) == Some(false) => {
                    crate::say!(
                        "removing stale lock {} (pid {} on {} is gone)",
                        path.display(),
                        h.pid,
                        h.host
                    );
                    let _ = std::fs::remove_file(&path);
                }
                Ok(h) => {
                    return Err(format!(
                        "shard {index}/{count} of {} is already being processed by pid {} on {} (since {}). \
                         If that process is gone, remove {}",
                        out.display(),
                        h.pid,
                        h.host,
                        h.since,
                        path.display()
                    ));
                }
                // Removed in between: try again.
                Err(_) if !path.exists() => {}
                // Unreadable: never proof that its holder is gone.
                Err(why) => {
                    return Err(format!(
                        "the lock {} of shard {index}/{count} of {} cannot be read ({why}), so whether a run holds it is unknown. \
                         If no curate process works on this shard (check `ps` on every host that runs it), remove {} and run again",
                        path.display(),
                        out.display(),
                        path.display()
                    ));
                }
            },
            Err(e) => return Err(format!("creating {}: {e}", path.display())),
        }
    }
    Err(format!("could not take {}", path.display()))
}

/// Runs `f` holding the work directory's manifest lock (shards finishing together take
/// turns rewriting `labels/manifest.jsonl`).
pub fn with_manifest_lock<T>(out: &Path, f: impl FnOnce() -> T) -> Result<T, String> {
    let dir = locks_dir(out);
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let path = dir.join("manifest.lock");
    let started = std::time::Instant::now();
    loop {
        match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
            Ok(mut file) => {
                let _ = write!(file, "{} {}", std::process::id(), hostname());
                let _guard = ShardLock { path: path.clone() };
                return Ok(f());
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                // A holder killed mid-write leaves the file; after a minute it is stale.
                let age = std::fs::metadata(&path)
                    .and_then(|m| m.modified())
                    .ok()
                    .and_then(|t| t.elapsed().ok());
                if age.is_some_and(|a| a.as_secs() > 60) || started.elapsed().as_secs() > 120 {
                    let _ = std::fs::remove_file(&path);
                    continue;
                }
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            Err(e) => return Err(format!("creating {}: {e}", path.display())),
        }
    }
}

/// The shard of this process: `--shard I/N`, else `SLURM_ARRAY_TASK_ID` with
/// `CURATE_SHARD_COUNT` when set, or with `SLURM_ARRAY_TASK_COUNT` (and
/// `SLURM_ARRAY_TASK_MIN`), else Kubernetes'
/// `JOB_COMPLETION_INDEX` with `CURATE_SHARD_COUNT`; else the whole input.
pub fn shard_from_env(
    get: impl Fn(&str) -> Option<String>,
) -> Result<Option<(u32, u32, &'static str)>, String> {
    let num = |k: &str| -> Result<Option<u32>, String> {
        match get(k) {
            Some(v) if !v.trim().is_empty() => {
                v.trim().parse::<u32>().map(Some).map_err(|_| format!("{k}={v} is not a number"))
            }
            _ => Ok(None),
        }
    };
    // Resubmitting some tasks of an array (`--array=3,7`) changes Slurm's count and minimum:
    // CURATE_SHARD_COUNT keeps the original scheme, with the task id as the shard index.
    if let (Some(id), Some(count)) = (num("SLURM_ARRAY_TASK_ID")?, num("CURATE_SHARD_COUNT")?) {
        if id >= count {
            return Err(format!(
                "SLURM_ARRAY_TASK_ID {id} is not below CURATE_SHARD_COUNT {count}"
            ));
        }
        return Ok(Some((id, count, "SLURM_ARRAY_TASK_ID/CURATE_SHARD_COUNT")));
    }
    if let (Some(id), Some(count)) = (num("SLURM_ARRAY_TASK_ID")?, num("SLURM_ARRAY_TASK_COUNT")?) {
        let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        let index = id.checked_sub(min).ok_or_else(|| {
            format!("SLURM_ARRAY_TASK_ID {id} is below SLURM_ARRAY_TASK_MIN {min}")
        })?;
        if index >= count {
            return Err(format!(
                "SLURM array index {index} (task {id} − min {min}) is not below the task count {count}; use a contiguous --array=0-{}",
                count.saturating_sub(1)
            ));
        }
        return Ok(Some((index, count, "SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT")));
    }
    if let Some(index) = num("JOB_COMPLETION_INDEX")? {
        let count = num("CURATE_SHARD_COUNT")?.ok_or("JOB_COMPLETION_INDEX is set but CURATE_SHARD_COUNT is not: set it to the Job's completions")?;
        if index >= count {
            return Err(format!(
                "JOB_COMPLETION_INDEX {index} is not below CURATE_SHARD_COUNT {count}"
            ));
        }
        return Ok(Some((index, count, "JOB_COMPLETION_INDEX/CURATE_SHARD_COUNT")));
    }
    Ok(None)
}

#[cfg(test)]
mod tests;
