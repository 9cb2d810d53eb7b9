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
        if p.extension().is_none_or(|e| e != "lock")
            || p.file_name().is_some_and(|n| n == "manifest.lock")
        {
            continue;
        }
        let Some(info) =
            std::fs::read(&p).ok().and_then(|b| serde_json::from_slice::<LockInfo>(&b).ok())
        else {
            continue;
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
    // Another shard count in use at the same time would process items twice.
    for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
        let p = entry.path();
        if p.extension().is_none_or(|e| e != "lock")
            || p.file_name().is_some_and(|n| n == "manifest.lock")
        {
            continue;
        }
        let Some(other) =
            std::fs::read(&p).ok().and_then(|b| serde_json::from_slice::<LockInfo>(&b).ok())
        else {
            continue;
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
    let pid = std::process::id();
    let info = LockInfo {
        index,
        count,
        pid,
        start_ticks: start_ticks(pid).unwrap_or(0),
        host: hostname(),
        since: crate::timefmt::iso_utc(crate::timefmt::now_unix_ms()),
    };
    for _ in 0..2 {
        match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
            Ok(mut f) => {
                let bytes = serde_json::to_vec_pretty(&info)
                    .map_err(|e| format!("serialising {}: {e}", path.display()))?;
                f.write_all(&bytes).map_err(|e| format!("writing {}: {e}", path.display()))?;
                return Ok(ShardLock { path });
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                let held = std::fs::read(&path)
                    .ok()
                    .and_then(|b| serde_json::from_slice::<LockInfo>(&b).ok());
                match held {
                    Some(h) if alive(&h) == Some(false) => {
                        crate::say!(
                            "removing stale lock {} (pid {} on {} is gone)",
                            path.display(),
                            h.pid,
                            h.host
                        );
                        let _ = std::fs::remove_file(&path);
                    }
                    Some(h) => {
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
                    // Unreadable (torn write of a killed process): treat as stale.
                    None => {
                        let _ = std::fs::remove_file(&path);
                    }
                }
            }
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
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| pairs.iter().find(|(a, _)| *a == k).map(|(_, v)| v.to_string())
    }

    #[test]
    fn shards_come_from_slurm_or_kubernetes_variables() {
        assert_eq!(shard_from_env(env(&[])).unwrap(), None);
        let s =
            shard_from_env(env(&[("SLURM_ARRAY_TASK_ID", "2"), ("SLURM_ARRAY_TASK_COUNT", "3")]))
                .unwrap()
                .unwrap();
        assert_eq!((s.0, s.1), (2, 3));
        let s = shard_from_env(env(&[
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "4"),
        ]))
        .unwrap()
        .unwrap();
        assert_eq!((s.0, s.1), (1, 3));
        assert!(
            shard_from_env(env(&[("SLURM_ARRAY_TASK_ID", "3"), ("SLURM_ARRAY_TASK_COUNT", "3")]))
                .is_err()
        );
        // Tasks 3 and 7 of a 32-task array resubmitted as `--array=3,7`.
        let s = shard_from_env(env(&[
            ("SLURM_ARRAY_TASK_ID", "7"),
            ("SLURM_ARRAY_TASK_COUNT", "2"),
            ("SLURM_ARRAY_TASK_MIN", "3"),
            ("CURATE_SHARD_COUNT", "32"),
        ]))
        .unwrap()
        .unwrap();
        assert_eq!((s.0, s.1), (7, 32));
        let s = shard_from_env(env(&[("JOB_COMPLETION_INDEX", "0"), ("CURATE_SHARD_COUNT", "4")]))
            .unwrap()
            .unwrap();
        assert_eq!((s.0, s.1), (0, 4));
        assert!(
            shard_from_env(env(&[("JOB_COMPLETION_INDEX", "0")]))
                .unwrap_err()
                .contains("CURATE_SHARD_COUNT")
        );
    }

    #[test]
    fn a_live_lock_refuses_a_second_process_and_a_dead_one_is_taken_over() {
        let d = tempfile::tempdir().unwrap();
        let lock = acquire(d.path(), 0, 3).unwrap();
        let err = acquire(d.path(), 0, 3).unwrap_err();
        assert!(
            err.contains("already being processed")
                && err.contains(&std::process::id().to_string()),
            "{err}"
        );
        let err = acquire(d.path(), 1, 2).unwrap_err();
        assert!(err.contains("process items twice"), "{err}");
        assert!(acquire(d.path(), 1, 3).is_ok(), "another shard of the same scheme is fine");
        drop(lock);
        // A lock whose process is gone (pid 0 never is ours): stale, taken over.
        let info = LockInfo {
            index: 0,
            count: 3,
            pid: 999_999_999,
            start_ticks: 1,
            host: hostname(),
            since: "x".into(),
        };
        std::fs::write(
            d.path().join("locks/shard-0-of-3.lock"),
            serde_json::to_vec(&info).unwrap(),
        )
        .unwrap();
        assert!(acquire(d.path(), 0, 3).is_ok());
    }
}
