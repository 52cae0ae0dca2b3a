//! Turns the libraries' progress callbacks into indicatif bars on a terminal, into a
//! plain progress line every [`interval`] when stderr is not a terminal (a log file, a
//! batch job), or nothing with --quiet.
//!
//! Rate and time left count only the work done in this run: a resumed render starts at
//! the transients its checkpoint holds, and those did not take this run any time.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Seconds between the progress lines written when stderr is not a terminal:
/// `NLOS_PROGRESS_SECS` (a positive number) or 10.
pub fn interval() -> Duration {
    std::env::var("NLOS_PROGRESS_SECS")
        .ok()
        .and_then(|s| s.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map_or(Duration::from_secs(10), Duration::from_secs_f64)
}

enum Sink {
    Hidden,
    Bar(ProgressBar),
    Lines {
        label: String,
        every: Duration,
        state: Mutex<LineState>,
    },
}

#[derive(Default)]
struct LineState {
    /// When the first report came and how much was done then.
    first: Option<(Instant, u64)>,
    last_print: Option<Instant>,
    printed: bool,
    done: u64,
    total: u64,
}

pub struct Progress {
    sink: Sink,
    /// Whether the bar has seen its first report (its start, after a resume).
    started: Mutex<bool>,
}

/// "1 h 02 min", "3 min 05 s", "42 s".
fn duration_text(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600) / 60),
    }
}

impl LineState {
    /// "render: 512/4096 (12.5 %), 85.3/s, 42 s left".
    fn line(&self, label: &str, now: Instant) -> String {
        let pct = if self.total > 0 {
            100.0 * self.done as f64 / self.total as f64
        } else {
            0.0
        };
        let (t0, d0) = self.first.unwrap_or((now, self.done));
        let secs = now.duration_since(t0).as_secs_f64();
        let rate = if secs > 0.0 {
            self.done.saturating_sub(d0) as f64 / secs
        } else {
            0.0
        };
        let left = if rate > 0.0 {
            duration_text(self.total.saturating_sub(self.done) as f64 / rate)
        } else {
            "?".into()
        };
        format!(
            "{label}: {}/{} ({pct:.1} %), {rate:.3}/s, {left} left, {} elapsed",
            self.done,
            self.total,
            duration_text(secs)
        )
    }
}

impl Progress {
    pub fn new(label: &str, quiet: bool) -> Self {
        let sink = if quiet {
            Sink::Hidden
        } else if std::io::stderr().is_terminal() {
            let bar = ProgressBar::new(0);
            bar.set_style(
                ProgressStyle::with_template(
                    "{msg:>10} [{elapsed_precise}] {wide_bar} {pos}/{len} ({eta} left)",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_message(label.to_string());
            Sink::Bar(bar)
        } else {
            Sink::Lines {
                label: label.to_string(),
                every: interval(),
                state: Mutex::new(LineState::default()),
            }
        };
        Self {
            sink,
            started: Mutex::new(false),
        }
    }

    /// A callback with the libraries' `(done, total)` signature.
    pub fn callback(&self) -> impl Fn(u64, u64) + Sync + '_ {
        move |done, total| match &self.sink {
            Sink::Hidden => {}
            Sink::Bar(bar) => {
                if bar.length() != Some(total) {
                    bar.set_length(total);
                }
                bar.set_position(done);
                let mut started = self.started.lock().unwrap_or_else(|e| e.into_inner());
                if !*started {
                    // Work already done (a resumed checkpoint) took this run no time:
                    // the estimate starts from here (the tick records the position first).
                    bar.tick();
                    bar.reset_eta();
                    *started = true;
                }
            }
            Sink::Lines {
                label,
                every,
                state,
            } => {
                let now = Instant::now();
                let mut st = state.lock().unwrap_or_else(|e| e.into_inner());
                if st.first.is_none() {
                    st.first = Some((now, done));
                    st.last_print = Some(now);
                }
                st.done = done;
                st.total = total;
                if st
                    .last_print
                    .is_some_and(|t| now.duration_since(t) >= *every)
                {
                    st.last_print = Some(now);
                    st.printed = true;
                    eprintln!("{}", st.line(label, now));
                }
            }
        }
    }

    /// A log line above the bar (plain stderr when the bar is hidden or not on a
    /// terminal).
    pub fn println(&self, line: String) {
        match &self.sink {
            Sink::Bar(bar) => bar.println(line),
            Sink::Hidden | Sink::Lines { .. } => eprintln!("{line}"),
        }
    }

    pub fn finish(&self) {
        match &self.sink {
            Sink::Hidden => {}
            Sink::Bar(bar) => bar.finish_and_clear(),
            Sink::Lines { label, state, .. } => {
                let st = state.lock().unwrap_or_else(|e| e.into_inner());
                if st.printed {
                    eprintln!("{}", st.line(label, Instant::now()));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_and_time_left_count_only_this_runs_work() {
        let t0 = Instant::now();
        // Resumed at 3000 of 4000; 100 more in 10 s: 10/s, 900 left = 1 min 30 s.
        let st = LineState {
            first: Some((t0, 3000)),
            last_print: None,
            printed: false,
            done: 3100,
            total: 4000,
        };
        let line = st.line("render", t0 + Duration::from_secs(10));
        assert_eq!(
            line,
            "render: 3100/4000 (77.5 %), 10.000/s, 1 min 30 s left, 10 s elapsed"
        );
    }
}
