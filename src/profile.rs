//! `hnet bench --profile`: wall time per component of a training step (encoder, attention,
//! read-out, fusion, decoder, loss, backward, optimiser), so the next optimisation is chosen from
//! a measurement. Off unless [`start`] was called; on the CPU every op is synchronous, so a timer
//! around a section measures that section (on CUDA, kernels queue asynchronously and the times
//! mostly land where the host waits).
use std::cell::RefCell;
use std::time::Instant;

thread_local! {
    static TIMES: RefCell<Option<Vec<(&'static str, f64)>>> = const { RefCell::new(None) };
}

/// Starts collecting section times on this thread (clearing earlier ones).
pub fn start() {
    TIMES.with(|t| *t.borrow_mut() = Some(Vec::new()));
}

/// Stops collecting and returns the seconds per section name, in first-seen order.
pub fn take() -> Vec<(&'static str, f64)> {
    let all = TIMES.with(|t| t.borrow_mut().take()).unwrap_or_default();
    let mut sums: Vec<(&'static str, f64)> = Vec::new();
    for (name, s) in all {
        match sums.iter_mut().find(|(n, _)| *n == name) {
            Some(e) => e.1 += s,
            None => sums.push((name, s)),
        }
    }
    sums
}

/// Runs `f`, adding its wall time to section `name` when profiling.
pub fn time<T>(name: &'static str, f: impl FnOnce() -> T) -> T {
    if !TIMES.with(|t| t.borrow().is_some()) {
        return f();
    }
    let t0 = Instant::now();
    let out = f();
    let s = t0.elapsed().as_secs_f64();
    TIMES.with(|t| t.borrow_mut().as_mut().map(|v| v.push((name, s))));
    out
}

/// A section timed from its creation to its drop (for blocks that are awkward to wrap in a closure).
pub struct Section {
    name: &'static str,
    started: Option<Instant>,
}

impl Section {
    pub fn new(name: &'static str) -> Self {
        Section { name, started: TIMES.with(|t| t.borrow().is_some()).then(Instant::now) }
    }
}

impl Drop for Section {
    fn drop(&mut self) {
        if let Some(t0) = self.started {
            let s = t0.elapsed().as_secs_f64();
            TIMES.with(|t| t.borrow_mut().as_mut().map(|v| v.push((self.name, s))));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_add_up_only_while_profiling() {
        time("idle", || ());
        start();
        for _ in 0..3 {
            time("sleep", || std::thread::sleep(std::time::Duration::from_millis(5)));
        }
        time("other", || ());
        let t = take();
        assert_eq!(t.iter().map(|(n, _)| *n).collect::<Vec<_>>(), vec!["sleep", "other"]);
        assert!(t[0].1 >= 0.015, "{t:?}");
        assert!(take().is_empty(), "taking stops the collection");
    }
}
