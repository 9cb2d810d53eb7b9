//! Test harness: run the binary, find fixtures and the venv's Python, snapshot trees.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// `n` differently named copies of the six fixture panoramas in a plain folder `dir/in`
/// (three scenes `s0`–`s2`, images `p000.jpg`…).
pub fn fixture_copies(dir: &Path, n: usize) -> PathBuf {
    let input = dir.join("in");
    for i in 0..n {
        let scene = input.join(format!("s{}", i % 3));
        std::fs::create_dir_all(&scene).unwrap();
        let src = fixture(&format!("synth/scene_000{}/pano_0{}/rgb.jpg", i % 3, (i / 3) % 2));
        std::fs::copy(src, scene.join(format!("p{i:03}.jpg"))).unwrap();
    }
    input
}

/// A committed fixture.
pub fn fixture(rel: &str) -> PathBuf {
    root().join("fixtures").join(rel)
}

/// The `curate` binary under test.
pub fn curate() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_curate"));
    c.env_remove("CI");
    c
}

/// Runs and returns the output; prints it when the test fails.
pub fn run(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("spawn curate");
    eprintln!(
        "--- {:?}\nexit {:?}\nstdout:\n{}\nstderr:\n{}",
        cmd,
        out.status.code(),
        text(&out.stdout),
        text(&out.stderr)
    );
    out
}

/// Runs `curate args…` and returns the output.
pub fn curate_out(args: &[&str]) -> Output {
    run(curate().args(args))
}

/// A `curate` command line under construction (ripgrep's `TestCommand` style):
/// `Curate::new("run").input(&dir).out(&w).only("project").expect(0)`.
pub struct Curate {
    cmd: Command,
}

impl Curate {
    /// `curate SUBCOMMAND`.
    pub fn new(subcommand: &str) -> Self {
        let mut cmd = curate();
        cmd.arg(subcommand);
        Self { cmd }
    }

    /// `curate run --input … --out … --config configs/fixtures.toml`: the fixture models;
    /// the verifier is off unless a test server is given with [`Curate::vlm`].
    pub fn fixtures_run(input: &Path, out: &Path) -> Self {
        Self::new("run")
            .input(input)
            .out(out)
            .config(&root().join("configs/fixtures.toml"))
            .set("verify.enabled=false")
    }

    /// One argument.
    pub fn arg(mut self, a: impl AsRef<std::ffi::OsStr>) -> Self {
        self.cmd.arg(a);
        self
    }

    /// Several arguments.
    pub fn args<I, S>(mut self, a: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: AsRef<std::ffi::OsStr>,
    {
        self.cmd.args(a);
        self
    }

    /// `--input DIR`.
    pub fn input(self, dir: &Path) -> Self {
        self.arg("--input").arg(dir)
    }

    /// `--out DIR`.
    pub fn out(self, dir: &Path) -> Self {
        self.arg("--out").arg(dir)
    }

    /// `--config FILE`.
    pub fn config(self, file: &Path) -> Self {
        self.arg("--config").arg(file)
    }

    /// `--set KEY=VALUE`.
    pub fn set(self, kv: &str) -> Self {
        self.arg("--set").arg(kv)
    }

    /// `--only STAGE`.
    pub fn only(self, stage: &str) -> Self {
        self.arg("--only").arg(stage)
    }

    /// The verifier on, against a test server at `base_url`.
    pub fn vlm(self, base_url: &str) -> Self {
        self.set("verify.enabled=true").set(&format!("verify.base_url={base_url}"))
    }

    /// The working directory it runs in (for relative `--input`/`--out`).
    pub fn current_dir(mut self, dir: &Path) -> Self {
        self.cmd.current_dir(dir);
        self
    }

    /// An environment variable.
    pub fn env(mut self, k: &str, v: impl AsRef<std::ffi::OsStr>) -> Self {
        self.cmd.env(k, v);
        self
    }

    /// Runs it and returns what it printed (shown when the test fails).
    pub fn output(mut self) -> Out {
        Out(run(&mut self.cmd))
    }

    /// Runs it and asserts the exit code.
    pub fn expect(self, code_expected: i32) -> Out {
        let o = self.output();
        assert_eq!(o.code(), code_expected, "exit code; stderr:\n{}", o.stderr());
        o
    }

    /// Starts it without waiting, its output piped (read it with `wait_with_output`).
    pub fn spawn(mut self) -> std::process::Child {
        self.cmd
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn curate")
    }
}

/// What a command printed, and how it ended.
pub struct Out(pub Output);

impl Out {
    /// The exit code.
    pub fn code(&self) -> i32 {
        code(&self.0)
    }

    /// Standard output, lossy UTF-8.
    pub fn stdout(&self) -> String {
        text(&self.0.stdout)
    }

    /// Standard error, lossy UTF-8.
    pub fn stderr(&self) -> String {
        text(&self.0.stderr)
    }

    /// Standard output as JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.0.stdout)
            .unwrap_or_else(|e| panic!("stdout is not JSON ({e}):\n{}", self.stdout()))
    }
}

/// Lossy UTF-8.
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The exit code.
pub fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

/// The venv's Python (created by `make test`).
pub fn python() -> Command {
    let py = std::env::var_os("CURATE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"));
    assert!(
        py.exists(),
        "{} not found: run `make test` (it creates the .venv with the reference tools)",
        py.display()
    );
    Command::new(py)
}

/// A fresh temporary directory.
pub fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// Every file under `dir` with its bytes, keyed by relative path.
pub fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                // A file can vanish between listing and reading while a run renames it.
                if let Ok(bytes) = std::fs::read(&p) {
                    out.insert(rel, bytes);
                }
            }
        }
    }
    out
}

/// Files with their modification times.
pub fn mtimes(dir: &Path) -> BTreeMap<String, std::time::SystemTime> {
    tree(dir)
        .keys()
        .filter_map(|k| Some((k.clone(), std::fs::metadata(dir.join(k)).ok()?.modified().ok()?)))
        .collect()
}

/// Artifacts only: everything except stage records (they hold timings), run records and the
/// effective-config copy.
pub fn artifacts(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    tree(dir)
        .into_iter()
        .filter(|(k, _)| {
            !k.ends_with("stage.json") && !k.starts_with("runs/") && !k.starts_with("cache/")
        })
        .collect()
}

/// Reads a JSON file.
pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(
        &std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap()
}

/// Copies a directory tree.
pub fn copy_dir(from: &Path, to: &Path) {
    for (rel, bytes) in tree(from) {
        let p = to.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
}

/// Decodes an image as RGB8.
pub fn rgb(path: &Path) -> image::RgbImage {
    image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8()
}

/// Sends signal `sig` to a spawned `curate` (`kill -SIG PID`).
pub fn signal(child: &std::process::Child, sig: i32) {
    let ok = std::process::Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(ok.success());
}

/// The newest run record under the work directory `w` (`runs/`, named by start time).
pub fn latest_run(w: &Path) -> serde_json::Value {
    let path = std::fs::read_dir(w.join("runs")).unwrap().map(|e| e.unwrap().path()).max().unwrap();
    json(&path)
}

/// After the box `in_box` of `label_rel` was repainted to `class` and the labels re-exported:
/// every other file of `labels/` (but the manifest) is as `before`, and that label map is
/// `old` outside the box and `class` inside it.
pub fn only_the_box_changed(
    before: &BTreeMap<String, Vec<u8>>,
    after: &BTreeMap<String, Vec<u8>>,
    label_rel: &str,
    old: &image::GrayImage,
    class: u8,
    in_box: impl Fn(u32, u32) -> bool,
) {
    for (k, v) in before {
        if k != label_rel && k != "manifest.jsonl" {
            assert_eq!(Some(v), after.get(k), "{k} changed");
        }
    }
    let new = image::load_from_memory(&after[label_rel]).unwrap().to_luma8();
    for (x, y, p) in new.enumerate_pixels() {
        let want = if in_box(x, y) { class } else { old.get_pixel(x, y).0[0] };
        assert_eq!(p.0[0], want, "pixel ({x}, {y})");
    }
}

/// How many kills a randomised crash test makes: `CURATE_CRASH_KILLS`, else `default`.
pub fn crash_kills(default: usize) -> usize {
    std::env::var("CURATE_CRASH_KILLS").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// `n` kill moments within a run that takes `full`, between 5% and 95% of it: random
/// (xorshift from `seed`) but the same on every machine.
pub fn kill_moments(seed: u64, full: std::time::Duration, n: usize) -> Vec<std::time::Duration> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let f = (x >> 11) as f64 / (1u64 << 53) as f64;
            full.mul_f64(0.05 + 0.9 * f)
        })
        .collect()
}
