//! What a run shows people: one indicatif bar per running stage (with ETA
//! once the worker reports a total) and one line per finished stage. When
//! stderr is not a terminal, only the lines are printed.

use crate::error::short;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::Path;
use std::time::Duration;

pub struct Reporter {
    multi: MultiProgress,
    interactive: bool,
    quiet: bool,
}

pub struct StageBar {
    bar: ProgressBar,
}

impl StageBar {
    pub fn update(&self, done: u64, total: u64, message: &str) {
        if total > 0 {
            if self.bar.length() != Some(total) {
                self.bar.set_length(total);
                self.bar.set_style(bar_style());
            }
            self.bar.set_position(done);
        }
        self.bar.set_message(message.to_string());
    }
    pub fn set_message(&self, m: &str) {
        self.bar.set_message(m.to_string());
    }
}

fn bar_style() -> ProgressStyle {
    ProgressStyle::with_template(
        "{prefix:>24.bold} [{bar:30.cyan/blue}] {pos}/{len} {msg} (ETA {eta})",
    )
    .expect("template")
    .progress_chars("=> ")
}

impl Reporter {
    pub fn new(quiet: bool) -> Reporter {
        let interactive = std::io::stderr().is_terminal() && !quiet;
        let target =
            if interactive { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() };
        Reporter { multi: MultiProgress::with_draw_target(target), interactive, quiet }
    }

    fn line(&self, s: String) {
        if self.quiet {
            return;
        }
        if self.interactive {
            let _ = self.multi.println(s);
        } else {
            eprintln!("{s}");
        }
    }

    pub fn overall(&self, total: u64) -> ProgressBar {
        let bar = self.multi.add(ProgressBar::new(total));
        bar.set_style(
            ProgressStyle::with_template("{prefix:>24.bold} {pos}/{len} stages, {elapsed}")
                .expect("template"),
        );
        bar.set_prefix("pipeline");
        bar
    }

    pub fn stage(&self, label: &str) -> StageBar {
        let bar = self.multi.add(ProgressBar::new_spinner());
        bar.set_style(
            ProgressStyle::with_template("{prefix:>24.bold} {spinner} {msg} {elapsed}")
                .expect("template"),
        );
        bar.set_prefix(label.to_string());
        bar.enable_steady_tick(Duration::from_millis(200));
        self.line(format!("{:>12} {label}", "running"));
        StageBar { bar }
    }

    pub fn cached(&self, label: &str, key: &str) {
        self.line(format!("{:>12} {label} [{}]", "fresh", short(key)));
    }

    pub fn finish_cached(&self, bar: StageBar, label: &str, key: &str) {
        bar.bar.finish_and_clear();
        self.line(format!("{:>12} {label} [{}] (made by another process)", "fresh", short(key)));
    }

    pub fn finish_computed(&self, bar: StageBar, label: &str, key: &str, secs: f64) {
        bar.bar.finish_and_clear();
        self.line(format!("{:>12} {label} [{}] in {secs:.1}s", "done", short(key)));
    }

    pub fn failed(&self, bar: StageBar, label: &str, why: &str, log: Option<&Path>) {
        bar.bar.finish_and_clear();
        let mut s = format!("{:>12} {label}: {why}", "FAILED");
        if let Some(log) = log {
            if let Ok(text) = std::fs::read_to_string(log) {
                let lines: Vec<&str> = text.lines().collect();
                let tail = &lines[lines.len().saturating_sub(15)..];
                for l in tail {
                    s.push_str(&format!("\n{:>12} | {l}", ""));
                }
            }
            s.push_str(&format!("\n{:>12} log: {}", "", log.display()));
        }
        self.line(s);
    }
}
