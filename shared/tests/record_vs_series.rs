//! A measured record read from a file gives the identification of the same record given as
//! a series (docs/method.md §4, "A record's resampler"): a band-limited bit speed known in
//! closed form is sampled once at the window's 100 Hz on its instants (a JSON `series` in
//! rad/s, which the series' linear interpolation reads exactly) and once at 137 Hz from an
//! offset (a CSV `record` in rpm, 17 significant digits, read by the Kaiser-windowed sinc).
//! Both analyses run on one set of simulations: the realizations are simulated once, for
//! the first job, and the second job's analysis reads the same outputs (the two jobs differ
//! only in their experiment, which no simulation reads).

use std::collections::BTreeMap;
use std::f64::consts::PI;

use serde_json::{Value, json};
use shared::identification::{
    Drawn, NumericsRecord, Plan, RealizationOutput, Task, analyze, plan, run_tasks,
};
use shared::job::JobSpec;
use shared::math;

/// A 20 s window of 2 000 samples (100 Hz) from 20 s of a 40 s history at Δt = 1 ms, six
/// δ of 40 realizations each, the calibration on (10 folds).
fn spec(experiment: Value) -> JobSpec {
    let spec = json!({
        "name": "record-vs-series",
        "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
        "deltas": [0.02, 0.04, 0.06, 0.08, 0.10, 0.12],
        "experiment": experiment,
        "sampling": {"batch_size": 10, "min_realizations": 40, "max_realizations": 40,
                     "window": 1, "tol": 1.0},
        "analysis": {"t_window": [20.0, 40.0], "n_t": 2000, "n_freq": 16},
    });
    JobSpec::from_json(&spec.to_string()).unwrap()
}

/// A trigonometric polynomial of period `period` from `t0`: its mean and the (cos, sin)
/// amplitudes of harmonics 1 … K.
struct Closed {
    t0: f64,
    period: f64,
    mean: f64,
    harmonics: Vec<(f64, f64)>,
}

impl Closed {
    /// The harmonics below `f_max` Hz of the discrete Fourier series of `x` (samples at
    /// `rate` from `t0`): a band-limited bit speed shaped like a simulated one.
    fn fit(x: &[f64], t0: f64, rate: f64, f_max: f64) -> Closed {
        let n = x.len();
        let period = n as f64 / rate;
        let k_max = (f_max * period) as usize;
        let mean = x.iter().sum::<f64>() / n as f64;
        let harmonics = (1..=k_max)
            .map(|k| {
                let (mut a, mut b) = (0.0, 0.0);
                for (j, v) in x.iter().enumerate() {
                    let (s, c) = math::sin_cos(2.0 * PI * ((k * j) % n) as f64 / n as f64);
                    a += v * c;
                    b += v * s;
                }
                (2.0 * a / n as f64, 2.0 * b / n as f64)
            })
            .collect();
        Closed {
            t0,
            period,
            mean,
            harmonics,
        }
    }

    fn at(&self, t: f64) -> f64 {
        let phase = 2.0 * PI * (t - self.t0) / self.period;
        self.mean
            + self
                .harmonics
                .iter()
                .enumerate()
                .map(|(k, (a, b))| {
                    let (s, c) = math::sin_cos((k + 1) as f64 * phase);
                    a * c + b * s
                })
                .sum::<f64>()
    }
}

#[test]
fn a_137_hz_rpm_record_with_an_offset_identifies_as_its_100_hz_series() {
    // The signal: a simulated bit speed (δ = 0.06, a germ no realization of the job uses)
    // reduced to its harmonics below 5 Hz — a mean of about 10 rad/s and the torsional
    // oscillations, inside the resampler's passband (40 Hz).
    let placeholder = spec(json!({"spectrum": {"values": vec![1.0; 16]}}));
    let base = placeholder.prepare().unwrap();
    let (_, record) = base
        .run(Task::Sample {
            delta_index: 2,
            index: 10_000,
        })
        .unwrap();
    let w = base.window;
    let signal = Closed::fit(&record.omega_bit, w.t_start, w.sample_rate(), 5.0);
    assert!((5.0..20.0).contains(&signal.mean), "{}", signal.mean);

    // The JSON series: at the window's instants, rad/s.
    let instants: Vec<f64> = (0..w.n_t)
        .map(|k| w.t_start + k as f64 * w.sample_interval())
        .collect();
    let series: Vec<f64> = instants.iter().map(|&t| signal.at(t)).collect();
    let a = spec(
        json!({"series": {"sample_rate_hz": 100.0, "t0_s": w.t_start,
                                   "omega_bit": series}}),
    )
    .prepare()
    .unwrap();
    // The CSV record: 137 Hz, the record's t = 0 at 18.7 s of the simulation, in rpm.
    let (rate, offset) = (137.0, 18.7);
    let rows = ((w.t_end + 1.5 - offset) * rate) as usize;
    let mut csv = String::from("time_s,bit_speed_rpm\n");
    for k in 0..rows {
        let t = k as f64 / rate;
        csv += &format!("{t:.16e},{:.16e}\n", signal.at(t + offset) * 30.0 / PI);
    }
    let b = spec(json!({"record": {"content": csv, "time": "time_s",
                                   "omega_bit": "bit_speed_rpm", "unit": "rpm",
                                   "offset_s": offset}}))
    .prepare()
    .unwrap();
    assert_eq!(a.model.params, b.model.params);
    assert_eq!(a.deltas, b.deltas);

    // One set of simulations: the deterministic run and every δ's realizations, for `a`.
    let det = run_tasks(&a, &[Task::Deterministic], 2)
        .pop()
        .unwrap()
        .unwrap();
    let mut samples: Vec<Vec<RealizationOutput>> = vec![Vec::new(); a.deltas.len()];
    loop {
        let mut tasks = Vec::new();
        for (d, outputs) in samples.iter().enumerate() {
            let drawn: Vec<Drawn> = outputs.iter().map(Drawn::of).collect();
            match plan(&a, d, &drawn) {
                Plan::Converged { .. } => {}
                Plan::NeedMore { up_to } => {
                    tasks.extend((outputs.len()..up_to).map(|i| Task::Sample {
                        delta_index: d,
                        index: i as u64,
                    }))
                }
                Plan::Exhausted { usable, drawn } => panic!("δ #{d}: {usable} of {drawn}"),
            }
        }
        if tasks.is_empty() {
            break;
        }
        for (task, out) in tasks.iter().zip(run_tasks(&a, &tasks, 2)) {
            if let Task::Sample { delta_index, .. } = task {
                samples[*delta_index].push(out.unwrap().0);
            }
        }
    }
    let none = BTreeMap::new();
    let from_series = analyze(
        &a,
        &samples,
        (&det.0, &det.1),
        &none,
        NumericsRecord::default(),
    )
    .unwrap();
    let from_record = analyze(
        &b,
        &samples,
        (&det.0, &det.1),
        &none,
        NumericsRecord::default(),
    )
    .unwrap();

    let relative = |x: &[f64], y: &[f64]| {
        x.iter()
            .zip(y)
            .map(|(x, y)| ((x - y) / x.abs().max(y.abs())).abs())
            .fold(0.0, f64::max)
    };
    let spectrum = relative(
        &from_series.experiment_spectrum,
        &from_record.experiment_spectrum,
    );
    let l = |r: &shared::identification::IdentificationResult| -> Vec<f64> {
        r.curve.iter().map(|p| p.log_likelihood).collect()
    };
    let curve = relative(&l(&from_series), &l(&from_record));
    eprintln!(
        "δ_opt {} and {}; set {:?} and {:?}; largest relative difference: spectrum {spectrum:.3e}, \
         L(δ) {curve:.3e}; L = {:?}",
        from_series.delta_opt,
        from_record.delta_opt,
        from_series.confidence_set.as_ref().map(|c| &c.deltas),
        from_record.confidence_set.as_ref().map(|c| &c.deltas),
        l(&from_series)
    );
    assert!(curve <= 1e-9, "L(δ) differs by {curve:e}");
    assert!(spectrum <= 1e-9, "the spectra differ by {spectrum:e}");
    assert_eq!(from_series.delta_opt, from_record.delta_opt);
    let set = |r: &shared::identification::IdentificationResult| {
        r.confidence_set.as_ref().map(|c| c.deltas.clone())
    };
    assert!(set(&from_series).is_some());
    assert_eq!(set(&from_series), set(&from_record));
    // Not a comparison of two empty analyses: the curve is finite and not flat.
    let curve_a = l(&from_series);
    assert!(curve_a.iter().all(|v| v.is_finite()), "{curve_a:?}");
    assert!(
        curve_a.iter().any(|v| (v - curve_a[0]).abs() > 1e-6),
        "{curve_a:?}"
    );
}
