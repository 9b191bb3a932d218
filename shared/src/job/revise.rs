//! A stored job's spec revised (docs/api.md, "Reanalysis" and "Jobs that grow"): under
//! a new `analysis` block, or with more realizations and more δ candidates. Each gives
//! the spec of the job a user would submit to get the same answer from scratch; because
//! a realization is a pure function of (model, Δt, window and grid, δ, seed, index), the
//! realizations already stored are exactly those the new spec would simulate, so the
//! result of the revised job equals that of the new spec, byte for byte.

use super::JobSpec;
use super::error::{JobError, err, parse_json};
use super::spec::AnalysisSpec;

/// `analysis` fields that decide what a realization stores (the spectrum's grid, the
/// window its moments and ω_bit are taken on), with their values in `a`: a reanalysis
/// keeps them.
fn stored_fields(a: &AnalysisSpec) -> [(&'static str, Vec<u64>); 4] {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    [
        ("t_window", bits(&a.t_window)),
        ("n_t", vec![a.n_t as u64]),
        ("band_hz", bits(&a.band_hz)),
        ("n_freq", vec![a.n_freq as u64]),
    ]
}

/// RFC 7386 JSON merge patch: the members of `patch` replace those of `target`, objects
/// merged member by member, `null` removing a member (which then takes its default).
fn merge(target: &mut serde_json::Value, patch: &serde_json::Value) {
    use serde_json::Value;
    let Value::Object(members) = patch else {
        *target = patch.clone();
        return;
    };
    if !target.is_object() {
        *target = Value::Object(Default::default());
    }
    let Value::Object(fields) = target else {
        unreachable!("made an object above")
    };
    for (key, value) in members {
        if value.is_null() {
            fields.remove(key);
        } else {
            merge(fields.entry(key.clone()).or_insert(Value::Null), value);
        }
    }
}

impl JobSpec {
    /// This spec with its `analysis` block changed by `patch` (a JSON merge patch, RFC
    /// 7386: the fields given replace the job's, the others stay as the job ran, `null`
    /// returns a field to its default). Refused, naming the field, when the patch does not
    /// read as an analysis block, or when it changes what the stored realizations were
    /// simulated for (`t_window`, `n_t`, `band_hz`, `n_freq`). The result is not yet
    /// validated: [`JobSpec::prepare`] does that.
    pub fn reanalysed(&self, patch: &serde_json::Value) -> Result<JobSpec, JobError> {
        if let Some(field) = self.led_by_its_analysis() {
            return err(
                field,
                format!(
                    "{field} followed the job's own analysis, and another analysis could have \
                     led it elsewhere: submit the spec with the new analysis block as a new \
                     job instead (it reuses every stored realization)"
                ),
            );
        }
        if !patch.is_object() {
            return err(
                "analysis",
                "must be an object of analysis fields, e.g. {\"likelihood\": \"common_basis\"}",
            );
        }
        let mut block = serde_json::to_value(&self.analysis).map_err(|e| JobError {
            field: "analysis".into(),
            message: e.to_string(),
        })?;
        merge(&mut block, patch);
        let analysis: AnalysisSpec = parse_json(&block.to_string()).map_err(|e| JobError {
            field: if e.field == "body" {
                "analysis".into()
            } else {
                format!("analysis.{}", e.field)
            },
            message: e.message,
        })?;
        for ((name, was), (_, now)) in stored_fields(&self.analysis)
            .into_iter()
            .zip(stored_fields(&analysis))
        {
            if was != now {
                return err(
                    format!("analysis.{name}"),
                    format!(
                        "the stored realizations were simulated for analysis.{name} = {}; a \
                         reanalysis keeps the window and the spectrum's grid (t_window, n_t, \
                         band_hz, n_freq): submit a new job to change them",
                        serde_json::to_value(&self.analysis)
                            .ok()
                            .and_then(|v| v.get(name).cloned())
                            .unwrap_or_default()
                    ),
                );
            }
        }
        Ok(JobSpec {
            analysis,
            ..self.clone()
        })
    }

    /// The field through which the job's sampling followed its own analyses (an
    /// adaptive grid, racing), if any: such a job is neither reanalysed nor grown.
    fn led_by_its_analysis(&self) -> Option<&'static str> {
        if self.deltas.adapt().is_some() {
            Some("deltas")
        } else if self.sampling.racing.is_some() {
            Some("sampling.racing")
        } else {
            None
        }
    }

    /// This spec grown: `max_realizations` per δ (at least the job's), and the δ grid
    /// `deltas` (every δ of the job in it, bit for bit; new ones anywhere). What a
    /// realization is does not change, so the job's stored realizations stay valid. The
    /// result is not yet validated: [`JobSpec::prepare`] does that (a grid strictly
    /// increasing, the limits).
    pub fn grown(
        &self,
        max_realizations: Option<usize>,
        deltas: Option<&[f64]>,
    ) -> Result<JobSpec, JobError> {
        let mut spec = self.clone();
        if let Some(max) = max_realizations {
            if max < self.sampling.max_realizations {
                return err(
                    "sampling.max_realizations",
                    format!(
                        "a job grows: at least its {} realizations per δ, got {max}",
                        self.sampling.max_realizations
                    ),
                );
            }
            spec.sampling.max_realizations = max;
        }
        if let Some(field) = self.led_by_its_analysis() {
            return err(
                field,
                format!(
                    "{field} follows the job's analyses, stage by stage: submit a new job to \
                     change it (it reuses every stored realization)"
                ),
            );
        }
        if let Some(grid) = deltas {
            if let Some(missing) = self
                .deltas
                .grid()
                .iter()
                .find(|d| !grid.iter().any(|g| g.to_bits() == d.to_bits()))
            {
                return err(
                    "deltas",
                    format!(
                        "a job grows: its grid keeps every δ it has, and {missing} is not in \
                         the new one"
                    ),
                );
            }
            spec.deltas = grid.to_vec().into();
        }
        Ok(spec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn spec() -> JobSpec {
        JobSpec::from_json(
            r#"{"model": {"preset": "axial-torsional"},
                "experiment": {"synthetic": {"delta": 0.05, "seed": 3}},
                "analysis": {"likelihood": "seed", "calibration": {"level": 0.9, "folds": 5}}}"#,
        )
        .unwrap()
    }

    #[test]
    fn a_patch_changes_the_fields_it_gives_and_keeps_the_others() {
        let base = spec();
        let new = base
            .reanalysed(&json!({"likelihood": "common_basis", "calibration": {"level": 0.8}}))
            .unwrap();
        assert_eq!(
            new.analysis.likelihood,
            super::super::Likelihood::CommonBasis
        );
        let c = new.analysis.calibration.as_ref().unwrap();
        assert_eq!((c.level, c.folds), (0.8, 5), "a nested member merged");
        assert_eq!(new.analysis.pca_eps, base.analysis.pca_eps);
        assert_eq!(
            (&new.model, &new.sampling, &new.deltas),
            (&base.model, &base.sampling, &base.deltas)
        );
        // null: back to the default; false: the calibration off.
        let off = base.reanalysed(&json!({"calibration": false})).unwrap();
        assert!(off.analysis.calibration.is_none());
        let default = base.reanalysed(&json!({"calibration": null})).unwrap();
        assert_eq!(
            default.analysis.calibration,
            Some(super::super::CalibrationSpec::default())
        );
        // An empty patch is the job's own analysis.
        assert_eq!(base.reanalysed(&json!({})).unwrap(), base);
    }

    #[test]
    fn a_patch_that_changes_what_was_stored_or_does_not_read_is_named() {
        let base = spec();
        for (patch, field) in [
            (json!({"t_window": [100.0, 250.0]}), "analysis.t_window"),
            (json!({"n_t": 5000}), "analysis.n_t"),
            (json!({"band_hz": [0.0, 2.0]}), "analysis.band_hz"),
            (json!({"n_freq": 100}), "analysis.n_freq"),
            (json!({"likelihood": "nope"}), "analysis.likelihood"),
            (json!({"pca_eps": "small"}), "analysis.pca_eps"),
            (json!({"colour": 1}), "analysis.colour"),
            (json!([1]), "analysis"),
        ] {
            let e = base.reanalysed(&patch).unwrap_err();
            assert_eq!(e.field, field, "{patch}: {e}");
        }
        // The same window written again is no change.
        assert!(
            base.reanalysed(&json!({"t_window": [150.0, 250.0]}))
                .is_ok()
        );
    }

    #[test]
    fn a_job_grows_but_never_shrinks() {
        let base = spec();
        let more = base.sampling.max_realizations + 500;
        let grid = [
            0.005, 0.01, 0.02, 0.025, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.1, 0.12,
        ];
        let grown = base.grown(Some(more), Some(&grid)).unwrap();
        assert_eq!(grown.sampling.max_realizations, more);
        assert_eq!(grown.deltas.grid().len(), 13);
        assert!(grown.prepare().is_ok());
        let e = base.grown(Some(10), None).unwrap_err();
        assert_eq!(e.field, "sampling.max_realizations");
        let e = base.grown(None, Some(&[0.01, 0.02])).unwrap_err();
        assert_eq!(e.field, "deltas");
        assert!(e.message.contains("0.03"), "{e}");
        assert_eq!(base.grown(None, None).unwrap(), base);
    }

    /// An adaptive grid's job neither grows by hand nor takes another analysis: either
    /// could have led its grid elsewhere.
    #[test]
    fn an_adaptive_grid_is_neither_grown_nor_reanalysed() {
        let mut base = spec();
        base.deltas =
            serde_json::from_value(json!({"from": 0.01, "to": 0.05, "step": 0.01, "adapt": {}}))
                .unwrap();
        let e = base
            .grown(Some(base.sampling.max_realizations + 1), None)
            .unwrap_err();
        assert_eq!(e.field, "deltas", "{e}");
        let e = base
            .reanalysed(&json!({"likelihood": "common_basis"}))
            .unwrap_err();
        assert_eq!(e.field, "deltas", "{e}");
        assert!(e.message.contains("new job"), "{e}");
    }
}
