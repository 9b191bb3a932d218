//! How far a job has got, on stderr, from its view (`GET /v1/jobs/{id}`): what
//! `coordinator local` and `coordinator wait` show while a job runs.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde_json::Value;

/// Progress on stderr: a bar per δ and the realizations per second on a terminal, a
/// plain line every few seconds otherwise.
pub struct Progress {
    started: Instant,
    terminal: bool,
    multi: MultiProgress,
    total: Option<ProgressBar>,
    bars: Vec<ProgressBar>,
    last_line: Instant,
}

impl Default for Progress {
    fn default() -> Progress {
        Progress::new()
    }
}

impl Progress {
    /// A display that starts now.
    pub fn new() -> Progress {
        Progress {
            started: Instant::now(),
            terminal: std::io::stderr().is_terminal(),
            multi: MultiProgress::new(),
            total: None,
            bars: Vec::new(),
            last_line: Instant::now(),
        }
    }

    /// Show the job view `job` (`GET /v1/jobs/{id}`).
    pub fn update(&mut self, job: &Value) {
        let done = job["progress"]["realizations_done"].as_u64().unwrap_or(0);
        let planned = job["progress"]["realizations_planned"]
            .as_u64()
            .unwrap_or(0);
        let rate = done as f64 / self.started.elapsed().as_secs_f64().max(1e-3);
        let state = job["state"].as_str().unwrap_or("?");
        let deltas = job["deltas"].as_array().cloned().unwrap_or_default();
        // The coordinator's estimate (docs/api.md, "Fair shares"): the most that is left
        // (every δ not converged sampled to its cap) at this job's rate of the last
        // minute; the prefix rule usually stops sooner.
        let eta = job["queue"]["eta_seconds"]
            .as_f64()
            .map_or(String::new(), |s| format!(", at most {} left", eta_text(s)));
        if !self.terminal {
            if self.last_line.elapsed() >= Duration::from_secs(5) {
                self.last_line = Instant::now();
                let converged = deltas.iter().filter(|d| d["converged"] == true).count();
                eprintln!(
                    "{state}: {done}/{planned} realizations, {rate:.1}/s, {converged}/{} deltas converged{eta}",
                    deltas.len()
                );
            }
            return;
        }
        if self.total.is_none() {
            let style = ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> ");
            let total = self.multi.add(ProgressBar::new(planned.max(1)));
            total.set_style(style.clone());
            total.set_prefix("all");
            for d in &deltas {
                let bar = self.multi.add(ProgressBar::new(1));
                bar.set_style(style.clone());
                bar.set_prefix(format!("δ={:.4}", d["delta"].as_f64().unwrap_or(f64::NAN)));
                self.bars.push(bar);
            }
            self.total = Some(total);
        }
        if let Some(total) = &self.total {
            total.set_length(planned.max(1));
            total.set_position(done);
            total.set_message(format!("{state}, {rate:.1} realizations/s{eta}"));
        }
        for (bar, d) in self.bars.iter().zip(&deltas) {
            let n = d["realizations"].as_u64().unwrap_or(0);
            let planned = d["planned"].as_u64().unwrap_or(0);
            let len = d["n_s"].as_u64().unwrap_or(planned).max(n).max(1);
            bar.set_length(len);
            bar.set_position(n);
            let conv = d["conv"]
                .as_f64()
                .map_or(String::new(), |c| format!("conv {c:.4e}"));
            let msg = if d["converged"] == true {
                format!("{conv} converged, n_s = {}", d["n_s"])
            } else {
                conv
            };
            bar.set_message(msg);
        }
    }

    /// End the bars and say how long it took.
    pub fn finish(&self) {
        if let Some(t) = &self.total {
            t.finish();
        }
        for b in &self.bars {
            b.finish();
        }
        eprintln!("done in {:.1} s", self.started.elapsed().as_secs_f64());
    }
}

/// A duration for a person: "45 s", "12 min", "3.2 h".
pub fn eta_text(seconds: f64) -> String {
    if seconds < 90.0 {
        format!("{seconds:.0} s")
    } else if seconds < 5400.0 {
        format!("{:.0} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_reads_in_the_unit_a_person_would_use() {
        assert_eq!(eta_text(44.6), "45 s");
        assert_eq!(eta_text(720.0), "12 min");
        assert_eq!(eta_text(11_520.0), "3.2 h");
    }
}
