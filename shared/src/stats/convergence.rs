//! When to stop the Monte Carlo at one δ (docs/method.md §2, seed section 5 and figure 3a).
//!
//! conv(n) = (1/n)·Σ_{i<n} conv_i is the running mean of the per-realization integrals
//! conv_i = ∫‖U‖² dt. The stopping rule looks only at conv over the **prefix** of realization indices
//! 0 … n − 1 and only at candidate sizes that are multiples of the batch size, so the number of
//! realizations n_s (and therefore every number computed from realizations 0 … n_s − 1) does not depend on
//! how many workers ran, in which order batches arrived, or which batches were re-run. A scheduler calls
//! [`verdict`] with the contiguous prefix it currently holds; the answer for a given prefix never changes
//! when more values are appended beyond the converged n_s, because values beyond n_s are never read.
//!
//! Rule (defaults from §2: batch 10, min 50, max 1000, window 3 batches, tol 1e-3): n_s is the smallest
//! multiple n of the batch size b with n ≥ min, n ≥ (window + 1)·b and
//! |conv(n) − conv(n − j·b)| / |conv(n)| < tol for every j = 1 … window; or max if no such n ≤ max exists.

use serde::{Deserialize, Serialize};

use super::error::AnalysisError;

/// The Monte Carlo stopping rule (docs/method.md §2): the one owner of the sampling
/// sizes' defaults ([`Default`]) and of their checks (`check_*`, [`Self::validate`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceRule {
    /// Realizations are scheduled and checked in batches of this size (candidates are its multiples).
    pub batch_size: usize,
    /// No δ converges with fewer realizations than this.
    pub min_realizations: usize,
    /// Hard cap: the δ is declared converged here at the latest (need not be a multiple of the batch).
    pub max_realizations: usize,
    /// Number of previous batches the relative change is checked against.
    pub window: usize,
    /// Relative-change threshold (strict `<`).
    pub tol: f64,
}

/// The defaults of docs/method.md §2; a job's `sampling` takes its defaults from here
/// (docs/api.md).
impl Default for ConvergenceRule {
    fn default() -> Self {
        Self {
            batch_size: 10,
            min_realizations: 50,
            max_realizations: 1000,
            window: 3,
            tol: 1e-3,
        }
    }
}

/// A check of a [`ConvergenceRule`] that failed: the field at fault and why. A job names
/// the field `sampling.{field}`; [`ConvergenceRule::validate`] reports
/// `"{field} {message}"`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{field} {message}")]
pub struct RuleViolation {
    /// The rule's field at fault (`batch_size`, `window`, …).
    pub field: &'static str,
    /// Why, as a phrase that follows the field's name.
    pub message: String,
}

fn violation(field: &'static str, message: String) -> Result<(), RuleViolation> {
    Err(RuleViolation { field, message })
}

/// The checks of a rule, one per condition. They are the only statement of what a valid
/// rule is: [`ConvergenceRule::validate`] runs them all, and a job's validation runs them
/// interleaved with its own limits, each in the order its errors have always come.
impl ConvergenceRule {
    /// batch_size ≥ 1.
    pub fn check_batch_size(&self) -> Result<(), RuleViolation> {
        if self.batch_size < 1 {
            return violation("batch_size", "must be >= 1".into());
        }
        Ok(())
    }

    /// min_realizations ≥ 2.
    pub fn check_min_realizations(&self) -> Result<(), RuleViolation> {
        if self.min_realizations < 2 {
            return violation(
                "min_realizations",
                format!(
                    "must be >= 2 (a covariance needs two samples), got {}",
                    self.min_realizations
                ),
            );
        }
        Ok(())
    }

    /// max_realizations ≥ min_realizations.
    pub fn check_max_realizations(&self) -> Result<(), RuleViolation> {
        if self.max_realizations < self.min_realizations {
            return violation(
                "max_realizations",
                format!(
                    "must be >= min_realizations ({}), got {}",
                    self.min_realizations, self.max_realizations
                ),
            );
        }
        Ok(())
    }

    /// window ≥ 1 batch.
    pub fn check_window(&self) -> Result<(), RuleViolation> {
        if self.window < 1 {
            return violation("window", "must be >= 1 batch".into());
        }
        Ok(())
    }

    /// tol finite and > 0.
    pub fn check_tol(&self) -> Result<(), RuleViolation> {
        if !(self.tol.is_finite() && self.tol > 0.0) {
            return violation(
                "tol",
                format!("must be a finite number > 0, got {}", self.tol),
            );
        }
        Ok(())
    }

    /// (window + 1)·batch_size representable (the first candidate n_s).
    pub fn check_representable(&self) -> Result<(), RuleViolation> {
        if self
            .window
            .checked_add(1)
            .and_then(|w| w.checked_mul(self.batch_size))
            .is_none()
        {
            return violation(
                "window",
                "is too large: (window + 1) * batch_size overflows".into(),
            );
        }
        Ok(())
    }

    /// batch_size ≤ max_realizations (a larger batch is never a candidate n_s).
    pub fn check_batch_fits(&self) -> Result<(), RuleViolation> {
        if self.batch_size > self.max_realizations {
            return violation("batch_size", "must be <= max_realizations".into());
        }
        Ok(())
    }

    /// window ≤ max_realizations (the window counts batches: a larger one never fits).
    pub fn check_window_fits(&self) -> Result<(), RuleViolation> {
        if self.window > self.max_realizations {
            return violation(
                "window",
                "must be <= max_realizations (it counts batches)".into(),
            );
        }
        Ok(())
    }

    /// Check the rule: batch_size ≥ 1, window ≥ 1, 2 ≤ min ≤ max, tol finite and > 0,
    /// (window + 1)·batch_size representable, and batch_size and window ≤ max. (With a
    /// batch or a window larger than max only the cap can decide, so [`verdict`] gives
    /// the same answer whether or not those two hold.)
    pub fn validate(&self) -> Result<(), AnalysisError> {
        self.check_batch_size()
            .and_then(|()| self.check_window())
            .and_then(|()| self.check_min_realizations())
            .and_then(|()| self.check_max_realizations())
            .and_then(|()| self.check_tol())
            .and_then(|()| self.check_representable())
            .and_then(|()| self.check_batch_fits())
            .and_then(|()| self.check_window_fits())
            .map_err(|v| AnalysisError::InvalidRule(v.to_string()))
    }

    /// The smallest candidate n_s: a multiple of batch_size, ≥ min_realizations and ≥ (window + 1)·b
    /// (so that conv(n − window·b) exists with at least one batch). Assumes a valid rule.
    fn first_candidate(&self) -> usize {
        let b = self.batch_size;
        let lower = self.min_realizations.max((self.window + 1) * b);
        lower.div_ceil(b).saturating_mul(b)
    }
}

/// conv(n) = mean of the first n values, for n = 1 … len (plain left-to-right sum: a pure function of
/// the prefix, hence reproducible).
pub fn conv_history(conv_i: &[f64]) -> Vec<f64> {
    let mut sum = 0.0;
    conv_i
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            sum += c;
            sum / (i + 1) as f64
        })
        .collect()
}

/// The stopping decision for one δ.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Analyse exactly realizations 0 … n_s − 1.
    Converged {
        /// n_s, the number of realizations to analyse.
        n_s: usize,
    },
    /// Nothing can be decided before realizations 0 … up_to − 1 are all available.
    NeedMore {
        /// The number of realizations needed before the next decision.
        up_to: usize,
    },
}

/// |a − b| / |a|, with 0/0 := 0 (identical values have not changed, e.g. an all-zero conv history).
fn rel_change(current: f64, previous: f64) -> f64 {
    let d = (current - previous).abs();
    if d == 0.0 { 0.0 } else { d / current.abs() }
}

/// The checked stopping rule: validates the rule, and every conv_i value it reads must be finite
/// (`NonFinite{what: "conv_i[i]"}`). Values beyond the converged n_s are never read.
pub fn try_verdict(
    conv_i_prefix: &[f64],
    rule: &ConvergenceRule,
) -> Result<Verdict, AnalysisError> {
    rule.validate()?;
    let b = rule.batch_size;
    let max = rule.max_realizations;
    let first = rule.first_candidate();
    let usable = conv_i_prefix.len().min(max);

    // Running history, read incrementally so values past the decision point are never touched.
    let mut hist = Vec::with_capacity(usable);
    let mut sum = 0.0;
    for (i, &c) in conv_i_prefix[..usable].iter().enumerate() {
        if !c.is_finite() {
            return Err(AnalysisError::NonFinite {
                what: format!("conv_i[{i}]"),
            });
        }
        sum += c;
        let n = i + 1;
        hist.push(sum / n as f64);
        if n >= first && n % b == 0 {
            let now = hist[n - 1];
            if (1..=rule.window).all(|j| rel_change(now, hist[n - j * b - 1]) < rule.tol) {
                return Ok(Verdict::Converged { n_s: n });
            }
        }
    }
    let len = conv_i_prefix.len();
    if len >= max {
        return Ok(Verdict::Converged { n_s: max });
    }
    // Next candidate strictly beyond what we hold, never below the first candidate, capped at max.
    let next_multiple = (len / b).saturating_add(1).saturating_mul(b);
    Ok(Verdict::NeedMore {
        up_to: next_multiple.max(first).min(max),
    })
}

/// The stopping rule of docs/method.md §2 for the contiguous prefix `conv_i_prefix` (realizations
/// 0 … len − 1).
///
/// Never panics. If [`try_verdict`] reports an error (invalid rule, non-finite conv_i) this degrades to
/// "no early stop": `NeedMore{up_to: max}` until `max_realizations` values are present, then
/// `Converged{n_s: max}` — the conservative, always-correct Monte Carlo. Callers that want the reason
/// validate the rule once when a job is accepted and use [`try_verdict`].
pub fn verdict(conv_i_prefix: &[f64], rule: &ConvergenceRule) -> Verdict {
    try_verdict(conv_i_prefix, rule).unwrap_or_else(|_| {
        let max = rule.max_realizations;
        if conv_i_prefix.len() >= max {
            Verdict::Converged { n_s: max }
        } else {
            Verdict::NeedMore { up_to: max }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule(b: usize, min: usize, max: usize, w: usize, tol: f64) -> ConvergenceRule {
        ConvergenceRule {
            batch_size: b,
            min_realizations: min,
            max_realizations: max,
            window: w,
            tol,
        }
    }

    /// conv_0 = 2, conv_i = 1 otherwise ⇒ conv(n) = (n + 1)/n. The largest relative change over the
    /// window is at j = 3: 30/((n − 30)(n + 1)) < 1e-3 ⇔ (n − 30)(n + 1) > 30 000: first at n = 190
    /// (160·191 = 30 560), not at 180 (150·181 = 27 150).
    fn drifting(len: usize) -> Vec<f64> {
        (0..len).map(|i| if i == 0 { 2.0 } else { 1.0 }).collect()
    }

    #[test]
    fn default_rule_is_the_spec_default_and_valid() {
        let r = ConvergenceRule::default();
        assert_eq!(r, rule(10, 50, 1000, 3, 1e-3));
        assert_eq!(r.validate(), Ok(()));
    }

    #[test]
    fn validate_rejects_each_bad_field() {
        let d = ConvergenceRule::default();
        let bads = [
            ConvergenceRule { batch_size: 0, ..d },
            ConvergenceRule { window: 0, ..d },
            ConvergenceRule {
                min_realizations: 1,
                ..d
            },
            ConvergenceRule {
                min_realizations: 1001,
                ..d
            },
            ConvergenceRule { tol: 0.0, ..d },
            ConvergenceRule { tol: -1e-3, ..d },
            ConvergenceRule { tol: f64::NAN, ..d },
            ConvergenceRule {
                tol: f64::INFINITY,
                ..d
            },
            ConvergenceRule {
                window: usize::MAX,
                ..d
            },
        ];
        for r in bads {
            assert!(
                matches!(r.validate(), Err(AnalysisError::InvalidRule(_))),
                "{r:?}"
            );
        }
    }

    #[test]
    fn conv_history_is_the_running_mean() {
        assert_eq!(
            conv_history(&[1.0, 2.0, 3.0, 4.0]),
            vec![1.0, 1.5, 2.0, 2.5]
        );
        assert!(conv_history(&[]).is_empty());
    }

    #[test]
    fn constant_sequence_converges_at_max_of_min_and_window_plus_one_batches() {
        let c = vec![3.7; 1000];
        assert_eq!(
            verdict(&c, &ConvergenceRule::default()),
            Verdict::Converged { n_s: 50 }
        );
        assert_eq!(
            verdict(&c, &rule(10, 20, 1000, 3, 1e-3)),
            Verdict::Converged { n_s: 40 }
        );
        assert_eq!(
            verdict(&c, &rule(20, 20, 1000, 3, 1e-3)),
            Verdict::Converged { n_s: 80 }
        );
        // min not a multiple of the batch: rounded up to the next multiple.
        assert_eq!(
            verdict(&c, &rule(10, 45, 1000, 3, 1e-3)),
            Verdict::Converged { n_s: 50 }
        );
    }

    #[test]
    fn all_zero_sequence_converges() {
        assert_eq!(
            verdict(&[0.0; 100], &ConvergenceRule::default()),
            Verdict::Converged { n_s: 50 }
        );
    }

    #[test]
    fn slowly_drifting_sequence_converges_later() {
        assert_eq!(
            verdict(&drifting(1000), &ConvergenceRule::default()),
            Verdict::Converged { n_s: 190 }
        );
        // A looser tolerance converges earlier: 30/((n − 30)(n + 1)) < 1e-2 ⇔ (n − 30)(n + 1) > 3000:
        // n = 70 gives 40·71 = 2840 ✗, n = 80 gives 50·81 = 4050 ✓.
        assert_eq!(
            verdict(&drifting(1000), &rule(10, 50, 1000, 3, 1e-2)),
            Verdict::Converged { n_s: 80 }
        );
    }

    #[test]
    fn max_caps_a_sequence_that_never_settles() {
        // conv_i = i: conv(n) = (n − 1)/2, relative change over 3 batches 30/(n − 1) ≫ 1e-3.
        let c: Vec<f64> = (0..1200).map(|i| i as f64).collect();
        let r = ConvergenceRule::default();
        assert_eq!(verdict(&c, &r), Verdict::Converged { n_s: 1000 });
        assert_eq!(verdict(&c[..1000], &r), Verdict::Converged { n_s: 1000 });
        assert_eq!(verdict(&c[..999], &r), Verdict::NeedMore { up_to: 1000 });
        // max not a multiple of the batch size.
        let r2 = rule(10, 50, 995, 3, 1e-3);
        assert_eq!(verdict(&c, &r2), Verdict::Converged { n_s: 995 });
        assert_eq!(verdict(&c[..990], &r2), Verdict::NeedMore { up_to: 995 });
        // max below the first candidate: only the cap can decide.
        let r3 = rule(10, 2, 30, 3, 1e-3);
        assert_eq!(verdict(&[1.0; 29], &r3), Verdict::NeedMore { up_to: 30 });
        assert_eq!(verdict(&[1.0; 30], &r3), Verdict::Converged { n_s: 30 });
    }

    #[test]
    fn short_prefix_needs_the_next_candidate() {
        let r = ConvergenceRule::default();
        assert_eq!(verdict(&[], &r), Verdict::NeedMore { up_to: 50 });
        assert_eq!(verdict(&[1.0; 37], &r), Verdict::NeedMore { up_to: 50 });
        assert_eq!(
            verdict(&drifting(150), &r),
            Verdict::NeedMore { up_to: 160 }
        );
        assert_eq!(
            verdict(&drifting(155), &r),
            Verdict::NeedMore { up_to: 160 }
        );
        assert_eq!(
            verdict(&drifting(189), &r),
            Verdict::NeedMore { up_to: 190 }
        );
    }

    #[test]
    fn result_does_not_depend_on_values_beyond_n_s() {
        let r = ConvergenceRule::default();
        let mut c = drifting(1000);
        // Garbage (even non-finite) beyond the converged n_s = 190 is never read.
        for (i, v) in c.iter_mut().enumerate().skip(190) {
            *v = if i % 7 == 0 { f64::NAN } else { 1e6 * i as f64 };
        }
        for len in 0..=c.len() {
            match try_verdict(&c[..len], &r).unwrap() {
                Verdict::Converged { n_s } => {
                    assert!(len >= 190, "converged too early at len {len}");
                    assert_eq!(n_s, 190, "len {len}");
                }
                Verdict::NeedMore { up_to } => {
                    assert!(len < 190, "len {len}");
                    assert!(up_to > len && up_to <= 190, "len {len} up_to {up_to}");
                }
            }
        }
    }

    #[test]
    fn errors_are_reported_by_try_verdict_and_verdict_degrades_to_max() {
        let bad = ConvergenceRule {
            batch_size: 0,
            ..Default::default()
        };
        assert!(matches!(
            try_verdict(&[1.0; 10], &bad),
            Err(AnalysisError::InvalidRule(_))
        ));
        assert_eq!(verdict(&[1.0; 10], &bad), Verdict::NeedMore { up_to: 1000 });
        assert_eq!(
            verdict(&[1.0; 1000], &bad),
            Verdict::Converged { n_s: 1000 }
        );

        let mut c = vec![1.0; 100];
        c[3] = f64::INFINITY;
        let r = ConvergenceRule::default();
        assert_eq!(
            try_verdict(&c, &r),
            Err(AnalysisError::NonFinite {
                what: "conv_i[3]".into()
            })
        );
        assert_eq!(verdict(&c, &r), Verdict::NeedMore { up_to: 1000 });
    }
}
