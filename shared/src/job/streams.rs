//! The streams of a job: the sequences of realizations it simulates, each named by a
//! key that digests everything its realizations are a function of (docs/api.md, "Reuse
//! across jobs"). Realization i of a stream is a pure function of the stream and i, so
//! two jobs with a stream of the same key need its realizations once: the coordinator
//! stores them once and lets every job with that key read them.
//!
//! What a key covers: the numerics fingerprint the realizations are computed with, the
//! preset and every resolved model parameter (Δt and the simulated time among them), the
//! window (`t_window`, `n_t`) and the spectrum's grid (`band_hz`, `n_freq`), the
//! figures' decimation, and then the stream's own: the deterministic run; the
//! experiments (the whole `experiment` field: index e of one list is not index e of
//! another); the samples of one δ (its bits and `sampling.seed`). Not covered, because
//! no realization depends on it: the name, the δ grid around a δ, the sampling's sizes,
//! its stopping rule and rejection, and the analysis beyond the window and the grid.

use sha2::{Digest, Sha256};

use super::{FIGURE_DECIMATION, PreparedJob};

/// The stream keys of a job (64 hex digits each).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StreamKeys {
    /// The deterministic run's.
    pub deterministic: String,
    /// The synthetic experiments' (their index in the job is the row's index).
    pub experiments: String,
    /// The samples of each δ, in grid order.
    pub samples: Vec<String>,
}

impl PreparedJob {
    /// The keys of this job's streams when computed with the numerics `fingerprint`.
    pub fn stream_keys(&self, fingerprint: &str) -> StreamKeys {
        let mut common = Sha256::new();
        common.update(b"drillid streams 1\0");
        common.update(fingerprint.as_bytes());
        common.update(b"\0");
        common.update(self.spec.model.preset.as_bytes());
        common.update(b"\0");
        for (name, value) in self.model.params.to_map() {
            common.update(name.as_bytes());
            common.update(b"=");
            common.update(value.to_bits().to_le_bytes());
        }
        let a = &self.spec.analysis;
        for x in a.t_window.iter().chain(&a.band_hz) {
            common.update(x.to_bits().to_le_bytes());
        }
        for n in [a.n_t, a.n_freq, FIGURE_DECIMATION] {
            common.update((n as u64).to_le_bytes());
        }
        let key = |tail: &[&[u8]]| {
            let mut h = common.clone();
            for part in tail {
                h.update(part);
                h.update(b"\0");
            }
            h.finalize()
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect::<String>()
        };
        let experiments = serde_json::to_string(&self.spec.experiment).unwrap_or_default();
        let seed = self.spec.sampling.seed.to_le_bytes();
        StreamKeys {
            deterministic: key(&[b"deterministic"]),
            experiments: key(&[b"experiments", experiments.as_bytes()]),
            samples: self
                .deltas
                .iter()
                .map(|d| key(&[b"sample", &seed, &d.value().to_bits().to_le_bytes()]))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::job::JobSpec;

    fn keys(spec: &str) -> super::StreamKeys {
        JobSpec::from_json(spec)
            .unwrap()
            .prepare()
            .unwrap()
            .stream_keys("0123456789abcdef")
    }

    const BASE: &str = r#"{"name": "a", "model": {"preset": "axial-torsional", "params": {"dt": 0.001}},
        "deltas": [0.02, 0.04], "experiment": {"synthetic": {"delta": 0.03, "seed": 5}},
        "sampling": {"seed": 3, "max_realizations": 100}}"#;

    #[test]
    fn what_no_realization_depends_on_leaves_the_keys_alone() {
        let base = keys(BASE);
        let other = keys(
            &BASE
                .replace(r#""name": "a""#, r#""name": "b""#)
                .replace("[0.02, 0.04]", "[0.01, 0.02, 0.03, 0.04]")
                .replace(
                    r#""max_realizations": 100"#,
                    r#""max_realizations": 200, "tol": 0.1"#,
                ),
        );
        assert_eq!(base.deterministic, other.deterministic);
        assert_eq!(base.experiments, other.experiments);
        // δ 0.02 and 0.04 are #0, #1 of one grid and #1, #3 of the other.
        assert_eq!(
            base.samples,
            [other.samples[1].clone(), other.samples[3].clone()]
        );
        assert_eq!(base.samples[0].len(), 64);
    }

    #[test]
    fn what_a_realization_depends_on_changes_its_keys() {
        let base = keys(BASE);
        let seed = keys(&BASE.replace(r#""seed": 3"#, r#""seed": 4"#));
        assert_eq!(seed.deterministic, base.deterministic);
        assert!(seed.samples.iter().zip(&base.samples).all(|(a, b)| a != b));
        let dt = keys(&BASE.replace(r#""dt": 0.001"#, r#""dt": 0.0005"#));
        assert_ne!(dt.deterministic, base.deterministic);
        assert_ne!(dt.samples[0], base.samples[0]);
        let experiment = keys(&BASE.replace(r#""seed": 5"#, r#""seed": 6"#));
        assert_ne!(experiment.experiments, base.experiments);
        assert_eq!(experiment.samples, base.samples);
        let window = keys(&BASE.replace(
            r#""sampling""#,
            r#""analysis": {"t_window": [100.0, 250.0], "n_t": 15000}, "sampling""#,
        ));
        assert_ne!(window.samples[0], base.samples[0]);
        let other = JobSpec::from_json(BASE)
            .unwrap()
            .prepare()
            .unwrap()
            .stream_keys("fedcba9876543210");
        assert_ne!(other.samples[0], base.samples[0]);
        assert_ne!(base.samples[0], base.samples[1]);
    }
}
