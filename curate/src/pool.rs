//! The pipelined worker pool: one pool of threads per step, joined by bounded queues, so
//! the steps of different items overlap while memory stays bounded (each queue holds a few
//! items). It knows nothing of stages; the runner gives it items and a step function.

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How a step's workers spent the run: processing, and waiting for input after their first
/// item (for a model stage, the time the model sat idle waiting for the steps before it).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Busy {
    /// Time spent in the step function.
    pub busy: Duration,
    /// Time spent waiting for the next item after the first.
    pub wait: Duration,
}

/// Runs `items` through `workers.len()` steps in order: step `i` has `workers[i]` threads,
/// each calling `step(i, &mut item)`; an item leaves step `i` for step `i + 1` through a
/// queue of `2·workers[i+1] + 2` places. Finished items are handed to `finish` on the
/// calling thread, in completion order. Returns each step's [`Busy`] totals.
pub fn run_pipeline<T, I, S, F>(items: I, workers: &[usize], step: &S, mut finish: F) -> Vec<Busy>
where
    T: Send,
    I: Iterator<Item = T> + Send,
    S: Fn(usize, &mut T) + Sync,
    F: FnMut(T),
{
    let n = workers.len();
    // Queue i feeds step i; queue n collects finished items.
    let mut senders = Vec::with_capacity(n + 1);
    let mut receivers = Vec::with_capacity(n + 1);
    for i in 0..=n {
        let cap = if i < n { 2 * workers[i].max(1) + 2 } else { 64 };
        let (tx, rx) = crossbeam_channel::bounded::<T>(cap);
        senders.push(tx);
        receivers.push(rx);
    }
    let busy: Vec<Mutex<Busy>> = (0..n).map(|_| Mutex::new(Busy::default())).collect();
    std::thread::scope(|s| {
        let feed = senders[0].clone();
        s.spawn(move || {
            for item in items {
                if feed.send(item).is_err() {
                    break;
                }
            }
        });
        for (si, &count) in workers.iter().enumerate() {
            for _ in 0..count.max(1) {
                let (rx, tx) = (receivers[si].clone(), senders[si + 1].clone());
                let total = &busy[si];
                s.spawn(move || {
                    let mut local = Busy::default();
                    let mut waiting = Instant::now();
                    let mut first = true;
                    while let Ok(mut item) = rx.recv() {
                        if !first {
                            local.wait += waiting.elapsed();
                        }
                        first = false;
                        let t = Instant::now();
                        step(si, &mut item);
                        local.busy += t.elapsed();
                        if tx.send(item).is_err() {
                            break;
                        }
                        waiting = Instant::now();
                    }
                    if let Ok(mut b) = total.lock() {
                        b.busy += local.busy;
                        b.wait += local.wait;
                    }
                });
            }
        }
        // Only the workers hold queue ends now: a step's queue closes when the one before
        // it has finished.
        senders.clear();
        let done = receivers.pop();
        receivers.clear();
        if let Some(done) = done {
            for item in done.iter() {
                finish(item);
            }
        }
    });
    busy.iter().map(|b| b.lock().map(|b| *b).unwrap_or_default()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_passes_every_step_in_order_whatever_the_thread_counts() {
        let items = (0..200u32).map(|i| (i, Vec::<usize>::new()));
        let mut out = Vec::new();
        let busy = run_pipeline(
            items,
            &[3, 1, 2],
            &|si, item: &mut (u32, Vec<usize>)| item.1.push(si),
            |item| out.push(item),
        );
        assert_eq!(busy.len(), 3);
        out.sort_by_key(|i| i.0);
        assert_eq!(out.len(), 200);
        assert!(out.iter().all(|(_, steps)| steps == &[0, 1, 2]));
    }

    #[test]
    fn no_steps_passes_items_straight_through() {
        let mut out = Vec::new();
        run_pipeline(0..5, &[], &|_, _: &mut i32| {}, |i| out.push(i));
        out.sort();
        assert_eq!(out, vec![0, 1, 2, 3, 4]);
    }
}
