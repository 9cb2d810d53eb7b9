//! Progress reporting: one bar per stage on a terminal, plain log lines elsewhere.

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How progress is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgressMode {
    /// Bars on a terminal, log lines otherwise.
    Auto,
    /// Log lines only.
    Log,
    /// Nothing.
    Quiet,
}

struct LineState {
    last: Instant,
    done: u64,
    started: Instant,
}

/// One counter per stage.
pub struct StageProgress {
    name: String,
    total: u64,
    bar: Option<ProgressBar>,
    line: Option<Mutex<LineState>>,
    extra: Mutex<String>,
}

impl StageProgress {
    /// One more item finished (ran, skipped or failed).
    pub fn inc(&self) {
        if let Some(bar) = &self.bar {
            bar.inc(1);
        }
        if let Some(line) = &self.line
            && let Ok(mut s) = line.lock()
        {
            s.done += 1;
            let now = Instant::now();
            if s.done == self.total || now.duration_since(s.last) >= Duration::from_secs(5) {
                s.last = now;
                let secs = now.duration_since(s.started).as_secs_f64().max(1e-3);
                let rate = s.done as f64 / secs;
                let eta = if rate > 0.0 { (self.total - s.done) as f64 / rate } else { 0.0 };
                let extra = self.extra.lock().map(|e| e.clone()).unwrap_or_default();
                crate::say!(
                    "[{}] {}/{} images ({rate:.1}/s, eta {eta:.0}s){}{}",
                    self.name,
                    s.done,
                    self.total,
                    if extra.is_empty() { "" } else { ", " },
                    extra
                );
            }
        }
    }

    /// Replaces the stage's extra text (verify: requests in flight, verdict counts).
    pub fn set_message(&self, msg: String) {
        if let Some(bar) = &self.bar {
            bar.set_message(msg.clone());
        }
        if let Ok(mut e) = self.extra.lock() {
            *e = msg;
        }
    }

    /// Marks the stage finished. A bar whose items were not all reached (the run stopped)
    /// is left where it stands: indicatif's `finish` would fill it to the total.
    /// In log mode a stage left short says so.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            if bar.position() >= self.total {
                bar.finish();
            } else {
                bar.abandon();
            }
        }
        if let Some(line) = &self.line
            && let Ok(s) = line.lock()
            && s.done < self.total
        {
            crate::say!(
                "[{}] {}/{} images; {} not reached",
                self.name,
                s.done,
                self.total,
                self.total - s.done
            );
        }
    }
}

/// All the stage counters of a run.
pub struct Progress {
    _multi: Option<MultiProgress>,
    stages: Vec<Option<StageProgress>>,
}

impl Progress {
    /// Creates one counter per stage name; `None` is a stage this run passes through without
    /// running (`--only`), which gets no counter.
    pub fn new(mode: ProgressMode, names: &[Option<&str>], total: u64) -> Self {
        let term = std::io::stderr().is_terminal() && std::env::var_os("CI").is_none();
        let bars = mode == ProgressMode::Auto && term;
        let lines = (mode == ProgressMode::Auto && !term) || mode == ProgressMode::Log;
        let multi = bars.then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr()));
        let style = ProgressStyle::with_template(
            "{prefix:>8} [{bar:30}] {pos}/{len} {per_sec:>9} eta {eta:>4} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        let now = Instant::now();
        let stages = names
            .iter()
            .map(|name| {
                name.map(|name| StageProgress {
                    name: name.to_string(),
                    total,
                    bar: multi.as_ref().map(|m| {
                        let b = m.add(ProgressBar::new(total));
                        b.set_style(style.clone());
                        b.set_prefix(name.to_string());
                        b
                    }),
                    line: lines.then(|| Mutex::new(LineState { last: now, done: 0, started: now })),
                    extra: Mutex::new(String::new()),
                })
            })
            .collect();
        Self { _multi: multi, stages }
    }

    /// The counter of stage `i` (in the order given to `new`).
    pub fn stage(&self, i: usize) -> Option<&StageProgress> {
        self.stages.get(i).and_then(Option::as_ref)
    }

    /// Finishes every bar.
    pub fn finish(&self) {
        for s in self.stages.iter().flatten() {
            s.finish();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hidden_stage(total: u64) -> StageProgress {
        StageProgress {
            name: "verify".into(),
            total,
            bar: Some(ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::hidden())),
            line: None,
            extra: Mutex::new(String::new()),
        }
    }

    #[test]
    fn a_stopped_stage_keeps_the_count_it_reached() {
        let stage = hidden_stage(6);
        stage.inc();
        stage.inc();
        stage.finish();
        assert_eq!(stage.bar.as_ref().map(ProgressBar::position), Some(2), "not 6/6");
        let done = hidden_stage(2);
        done.inc();
        done.inc();
        done.finish();
        assert!(done.bar.as_ref().is_some_and(ProgressBar::is_finished));
    }
}
