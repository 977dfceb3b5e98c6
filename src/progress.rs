//! Progress of long loops over frames, pairs or steps, in one style everywhere: a bar on standard
//! error when it is a terminal, and otherwise (a log file, CI) an info line every tenth of the
//! work, at most every 20 items, so long jobs are never silent.
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Progress over `len` `items` (e.g. "pairs"), labelled `verb` (e.g. "predicting").
pub struct Progress {
    bar: ProgressBar,
    verb: String,
    items: String,
    /// Off a terminal: progress goes to the log instead of a bar.
    log_lines: bool,
    /// Log a line every this many items (0 = never).
    every: AtomicU64,
    started: Instant,
}

impl Progress {
    /// Shown as a bar on a terminal and as log lines elsewhere.
    pub fn new(verb: &str, len: usize, items: &str) -> Self {
        Self::with_terminal(verb, len, items, std::io::stderr().is_terminal())
    }

    /// Neither drawn nor logged.
    pub fn hidden() -> Self {
        Progress {
            bar: ProgressBar::hidden(),
            verb: String::new(),
            items: String::new(),
            log_lines: false,
            every: AtomicU64::new(0),
            started: Instant::now(),
        }
    }

    fn with_terminal(verb: &str, len: usize, items: &str, terminal: bool) -> Self {
        let bar = if terminal { ProgressBar::new(len as u64) } else { ProgressBar::hidden() };
        let template =
            format!("{verb} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {items} {{msg}} ({{eta}} left)");
        bar.set_style(ProgressStyle::with_template(&template).expect("a valid template"));
        let p = Progress {
            bar,
            verb: verb.into(),
            items: items.into(),
            log_lines: !terminal,
            every: AtomicU64::new(0),
            started: Instant::now(),
        };
        p.set_len(len);
        p
    }

    /// The length, when it is known only after the progress was made.
    pub fn set_len(&self, len: usize) {
        self.bar.set_length(len as u64);
        self.every.store(if self.log_lines { (len as u64 / 10).clamp(1, 20) } else { 0 }, Ordering::Relaxed);
    }

    /// One more item done; `msg` (e.g. the loss) is shown beside the count.
    pub fn inc(&self, msg: impl FnOnce() -> String) {
        self.bar.inc(1);
        let pos = self.bar.position();
        let len = self.bar.length().unwrap_or(0);
        let every = self.every.load(Ordering::Relaxed);
        let due = every > 0 && (pos.is_multiple_of(every) || pos == len);
        if !self.bar.is_hidden() || due {
            let m = msg();
            if due {
                let rate = pos as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
                tracing::info!("{} {pos}/{len} {} {m} ({rate:.2} {}/s)", self.verb, self.items, self.items);
            } else {
                self.bar.set_message(m);
            }
        }
    }

    /// Prints `line` without tearing the bar.
    pub fn println(&self, line: &str) {
        if self.bar.is_hidden() {
            println!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_a_terminal_a_line_is_due_every_tenth_at_most_every_20() {
        let every =
            |len, terminal| Progress::with_terminal("adapting", len, "steps", terminal).every.load(Ordering::Relaxed);
        assert_eq!(every(200, false), 20);
        assert_eq!(every(12, false), 1);
        assert_eq!(every(50, false), 5);
        assert_eq!(every(50, true), 0, "a drawn bar logs nothing");
        let p = Progress::with_terminal("rendering", 10, "pairs", false);
        p.inc(String::new);
        p.inc(String::new);
        assert_eq!(p.bar.position(), 2);
    }
}
