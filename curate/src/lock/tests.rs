//! Tests of the lock files: taking, stale detection, the scheduler's shard variables.

use super::*;

fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
    move |k| pairs.iter().find(|(a, _)| *a == k).map(|(_, v)| v.to_string())
}

#[test]
fn shards_come_from_slurm_or_kubernetes_variables() {
    assert_eq!(shard_from_env(env(&[])).unwrap(), None);
    let s = shard_from_env(env(&[("SLURM_ARRAY_TASK_ID", "2"), ("SLURM_ARRAY_TASK_COUNT", "3")]))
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
        err.contains("already being processed") && err.contains(&std::process::id().to_string()),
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
    std::fs::write(d.path().join("locks/shard-0-of-3.lock"), serde_json::to_vec(&info).unwrap())
        .unwrap();
    assert!(acquire(d.path(), 0, 3).is_ok());
}

#[test]
fn an_unreadable_lock_is_never_taken_over_and_a_torn_one_is_judged_by_its_pid() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("locks/shard-0-of-1.lock");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    for junk in [&b""[..], b"\x00\x00garbage", b"{\"index\":0,\"cou"] {
        std::fs::write(&path, junk).unwrap();
        let err = acquire(d.path(), 0, 1).unwrap_err();
        assert!(err.contains("cannot be read") && err.contains("remove"), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), junk, "left as it was");
        assert_eq!(others_running(d.path()), vec![(0, 1)], "counted as held");
    }
    // Torn after the host: its pid is alive (this process), so it is held.
    let me = std::process::id();
    let torn = format!(
        "{{\"index\":0,\"count\":1,\"pid\":{me},\"start_ticks\":0,\"host\":\"{}\",\"si",
        hostname()
    );
    std::fs::write(&path, &torn).unwrap();
    assert!(acquire(d.path(), 0, 1).unwrap_err().contains("already being processed"));
    // The same with a pid that is gone: stale, taken over.
    std::fs::write(&path, torn.replace(&format!(":{me},"), ":999999999,")).unwrap();
    assert!(acquire(d.path(), 0, 1).is_ok());
}
