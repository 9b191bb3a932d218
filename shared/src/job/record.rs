//! `experiment.record`: a measured record as a CSV or TSV file (docs/api.md, "A record from a
//! file"), read, checked and resampled onto the window's instants by the band-limited
//! resampler (docs/method.md §4, "A record's resampler"); and [`inline_paths`], which puts a
//! file named by `"path"` into the spec as its `"content"` for the programs that read the
//! user's files (`coordinator local`, the command-line client).
//!
//! Why the checks are here and strict: a record is the user's own file, and every way it can
//! be wrong (a column that is not there, a cell that is not a number, time that repeats or
//! jumps, a rate too low for the band, a span too short for the window) is refused before the
//! job is stored, naming the entry and the row or column as a spreadsheet shows them (rows
//! from 1, the header and comment lines counted).

use std::f64::consts::PI;
use std::path::Path;

use super::error::{JobError, err};
use super::limits;
use super::spec::RecordSpec;
use crate::model::window::Window;
use crate::stats::channels::{Channels, Moments};
use crate::stats::resample::Resampler;

/// A step longer than this many median steps is a gap.
pub const GAP_STEPS: f64 = 1.5;

/// A time farther than this fraction of a step from the uniform grid through the first and
/// last rows makes the rate non-uniform (closer, the time is read as rounded and the sample
/// taken on the grid).
pub const UNIFORM_TOLERANCE: f64 = 0.25;

/// What a record gives the job: each bit-speed column on the window's instants (rad/s), and
/// the window moments of the channels it logs (zero where it logs none).
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Resampled {
    /// One series per `omega_bit` column, in the order given.
    pub omega_bit: Vec<Vec<f64>>,
    /// The window moments of ROP, TOB and WOB.
    pub channels: Channels,
}

/// The factor from the declared unit to rad/s.
fn unit_factor(field: &str, unit: &str) -> Result<f64, JobError> {
    match unit {
        "rad/s" => Ok(1.0),
        "rpm" => Ok(PI / 30.0),
        "Hz" => Ok(2.0 * PI),
        other => err(
            format!("{field}.unit"),
            format!(
                "unknown unit {other:?} of the bit speed: \"rad/s\", \"rpm\" or \"Hz\" \
                 (revolutions per second)"
            ),
        ),
    }
}

/// The delimiter: declared, or a tab when the header line (the first line that is neither
/// empty nor a `#` comment) holds one, else a comma.
fn delimiter(field: &str, declared: Option<&str>, content: &str) -> Result<u8, JobError> {
    match declared {
        Some("comma") => Ok(b','),
        Some("tab") => Ok(b'\t'),
        Some(other) => err(
            format!("{field}.delimiter"),
            format!("unknown delimiter {other:?}: \"comma\" or \"tab\" (absent: detected)"),
        ),
        None => {
            let header = content
                .lines()
                .find(|l| !l.trim().is_empty() && !l.starts_with('#'));
            Ok(if header.is_some_and(|l| l.contains('\t')) {
                b'\t'
            } else {
                b','
            })
        }
    }
}

/// The columns a record reads, by header name: (the field that names it, the name).
fn wanted(spec: &RecordSpec) -> Vec<(String, &str)> {
    let mut out = vec![("time".to_string(), spec.time.as_str())];
    let names = spec.omega_bit.names();
    for (i, name) in names.iter().enumerate() {
        let f = match &spec.omega_bit {
            super::spec::Columns::One(_) => "omega_bit".to_string(),
            super::spec::Columns::Many(_) => format!("omega_bit[{i}]"),
        };
        out.push((f, name.as_str()));
    }
    for (f, c) in [("rop", &spec.rop), ("tob", &spec.tob), ("wob", &spec.wob)] {
        if let Some(c) = c {
            out.push((f.to_string(), c.as_str()));
        }
    }
    out
}

/// The record's cells: each wanted column's numbers, and the row (line of the file) of each.
struct Table {
    columns: Vec<Vec<f64>>,
    rows: Vec<u64>,
}

/// Read the wanted columns of `content`: every cell a finite number.
fn read_table(
    field: &str,
    at: &dyn Fn(u64) -> String,
    delimiter: u8,
    content: &str,
    wanted: &[(String, &str)],
) -> Result<Table, JobError> {
    let content_field = format!("{field}.content");
    let mut reader = csv::ReaderBuilder::new()
        .delimiter(delimiter)
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_reader(content.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| JobError {
            field: content_field.clone(),
            message: format!("the header cannot be read: {e}"),
        })?
        .clone();
    let mut index = Vec::with_capacity(wanted.len());
    for (f, name) in wanted {
        let found: Vec<usize> = header
            .iter()
            .enumerate()
            .filter(|(_, h)| h == name)
            .map(|(i, _)| i)
            .collect();
        match found[..] {
            [i] => index.push(i),
            [] => {
                let shown: Vec<String> = header.iter().take(20).map(|h| format!("{h:?}")).collect();
                let delim = if delimiter == b'\t' { "tab" } else { "comma" };
                return err(
                    format!("{field}.{f}"),
                    format!(
                        "no column {name:?} in the header; its columns ({} of them, {delim}-separated) \
                         are {}{}",
                        header.len(),
                        shown.join(", "),
                        if header.len() > 20 { ", …" } else { "" }
                    ),
                );
            }
            _ => {
                let numbers: Vec<String> = found.iter().map(|i| (i + 1).to_string()).collect();
                return err(
                    format!("{field}.{f}"),
                    format!(
                        "the header names {name:?} more than once (columns {}): which one is meant?",
                        numbers.join(", ")
                    ),
                );
            }
        }
    }
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); wanted.len()];
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| JobError {
            field: content_field.clone(),
            message: e.to_string(),
        })?;
        let row = record.position().map_or(0, |p| p.line());
        if rows.len() >= limits::MAX_SERIES {
            return err(
                content_field,
                format!("more than {} rows of samples", limits::MAX_SERIES),
            );
        }
        for ((column, &i), (_, name)) in columns.iter_mut().zip(&index).zip(wanted) {
            let Some(cell) = record.get(i) else {
                return err(
                    content_field,
                    format!(
                        "{}: {} cells, but column {name:?} is cell {}",
                        at(row),
                        record.len(),
                        i + 1
                    ),
                );
            };
            let value = match cell.parse::<f64>() {
                Ok(v) if v.is_finite() => v,
                Ok(_) => {
                    return err(
                        content_field,
                        format!(
                            "{}, column {name:?}: {cell:?} is not a finite number",
                            at(row)
                        ),
                    );
                }
                Err(_) if cell.is_empty() => {
                    return err(
                        content_field,
                        format!("{}, column {name:?}: the cell is empty", at(row)),
                    );
                }
                Err(_) => {
                    return err(
                        content_field,
                        format!("{}, column {name:?}: {cell:?} is not a number", at(row)),
                    );
                }
            };
            column.push(value);
        }
        rows.push(row);
    }
    if rows.len() < 2 {
        return err(
            content_field,
            format!(
                "{} rows of samples below the header: a record needs at least 2",
                rows.len()
            ),
        );
    }
    Ok(Table { columns, rows })
}

/// The record's sample rate from its time column: increasing, without gaps, uniform to
/// within [`UNIFORM_TOLERANCE`] of a step. Returns the rate, Hz.
fn sample_rate(
    field: &str,
    at: &dyn Fn(u64) -> String,
    time: &[f64],
    rows: &[u64],
) -> Result<f64, JobError> {
    let content_field = format!("{field}.content");
    for k in 1..time.len() {
        if time[k] == time[k - 1] {
            return err(
                content_field,
                format!(
                    "{}: the time {} s repeats that of row {}: times must increase",
                    at(rows[k]),
                    time[k],
                    rows[k - 1]
                ),
            );
        }
        if time[k] < time[k - 1] {
            return err(
                content_field,
                format!(
                    "{}: the time {} s is before row {}'s {} s: times must increase",
                    at(rows[k]),
                    time[k],
                    rows[k - 1],
                    time[k - 1]
                ),
            );
        }
    }
    let steps: Vec<f64> = time.windows(2).map(|w| w[1] - w[0]).collect();
    let mut sorted = steps.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let gaps: Vec<usize> = (0..steps.len())
        .filter(|&k| steps[k] > GAP_STEPS * median)
        .collect();
    if !gaps.is_empty() {
        let shown: Vec<String> = gaps
            .iter()
            .take(3)
            .map(|&k| {
                format!(
                    "between rows {} and {} ({} s to {} s)",
                    rows[k],
                    rows[k + 1],
                    time[k],
                    time[k + 1]
                )
            })
            .collect();
        return err(
            content_field,
            format!(
                "{} gap{} in the time column, a step longer than {GAP_STEPS} × the median step \
                 {median} s: {}{}. A record must be sampled without gaps: split it at the gaps \
                 into several records",
                gaps.len(),
                if gaps.len() == 1 { "" } else { "s" },
                shown.join(", "),
                if gaps.len() > 3 { ", …" } else { "" }
            ),
        );
    }
    let n = time.len();
    let step = (time[n - 1] - time[0]) / (n - 1) as f64;
    let (k, off) = (0..n)
        .map(|k| (k, ((time[k] - (time[0] + k as f64 * step)) / step).abs()))
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    if off > UNIFORM_TOLERANCE {
        return err(
            content_field,
            format!(
                "{}: the time {} s is {off:.2} of a step off the uniform grid of {} Hz through the \
                 first and last rows (at most {UNIFORM_TOLERANCE}): the resampler needs a uniform \
                 sample rate",
                at(rows[k]),
                time[k],
                1.0 / step
            ),
        );
    }
    Ok(1.0 / step)
}

/// `experiment.record` (named `field`, e.g. `experiment[2].record`): read, checked, each
/// bit-speed column in rad/s and each channel resampled onto the window's instants. `band_top`
/// is `analysis.band_hz[1]`, which must lie in the resampler's passband.
pub(super) fn prepare_record(
    field: &str,
    spec: &RecordSpec,
    window: &Window,
    band_top: f64,
) -> Result<Resampled, JobError> {
    if spec.path.is_some() {
        return err(
            format!("{field}.path"),
            "the coordinator never reads a client's files: send the file's text as \"content\" \
             (coordinator local and the command-line client put a path's file there before they \
             submit)",
        );
    }
    let Some(content) = &spec.content else {
        return err(
            format!("{field}.content"),
            "missing: the file's text (or, with coordinator local, \"path\")",
        );
    };
    let factor = unit_factor(field, &spec.unit)?;
    let delimiter = delimiter(field, spec.delimiter.as_deref(), content)?;
    match (spec.offset_s, spec.align.as_deref()) {
        (Some(_), Some(_)) => {
            return err(format!("{field}.align"), "give offset_s or align, not both");
        }
        (None, None) => {
            return err(
                format!("{field}.offset_s"),
                "missing: the simulation's time of the record's t = 0 (s), or \"align\": \"window\"",
            );
        }
        (Some(o), None) if !o.is_finite() => {
            return err(format!("{field}.offset_s"), "must be a finite number");
        }
        (None, Some(a)) if a != "window" => {
            return err(
                format!("{field}.align"),
                format!(
                    "unknown alignment {a:?}: \"window\" (the record's first sample one resampler \
                     margin before the window's first instant)"
                ),
            );
        }
        _ => {}
    }
    let source = spec.source.clone();
    let at = move |row: u64| match &source {
        Some(s) => format!("{s}, row {row}"),
        None => format!("row {row}"),
    };
    let wanted = wanted(spec);
    let table = read_table(field, &at, delimiter, content, &wanted)?;
    let time = &table.columns[0];
    let rate = sample_rate(field, &at, time, &table.rows)?;

    let window_rate = window.sample_rate();
    let resampler = Resampler::new(rate, window_rate);
    if band_top > resampler.passband_hz() {
        return if rate < window_rate {
            err(
                format!("{field}.time"),
                format!(
                    "the record's sample rate is {rate} Hz: the band's top analysis.band_hz[1] = \
                     {band_top} Hz must lie in the resampler's passband, 0.8 × the Nyquist frequency \
                     {} Hz = {} Hz, so the record needs at least {} Hz",
                    0.5 * rate,
                    resampler.passband_hz(),
                    2.5 * band_top
                ),
            )
        } else {
            err(
                "analysis.band_hz",
                format!(
                    "f_hi = {band_top} Hz is above the passband of a record's resampler, 0.8 × the \
                     window's Nyquist frequency {} Hz = {} Hz",
                    0.5 * window_rate,
                    resampler.passband_hz()
                ),
            )
        };
    }
    let taps = resampler.taps() * window.n_t as f64;
    if taps > limits::MAX_RESAMPLE_TAPS {
        return err(
            format!("{field}.content"),
            format!(
                "a record at {rate} Hz read at the window's {} instants takes {taps:.2e} products, \
                 more than {:.0e}: decimate it first (a tenth of a window's rate above the band is \
                 ample)",
                window.n_t,
                limits::MAX_RESAMPLE_TAPS
            ),
        );
    }

    let margin = resampler.margin_s();
    let dt = window.sample_interval();
    let last = window.t_start + (window.n_t - 1) as f64 * dt;
    let (need_lo, need_hi) = (window.t_start - margin, last + margin);
    let n = time.len();
    let offset = match spec.offset_s {
        Some(o) => o,
        None => need_lo - time[0],
    };
    let first = time[0] + offset;
    let span = (n - 1) as f64 / rate;
    let end = first + span;
    let slack = 1e-9 * need_hi.abs().max(1.0);
    if first > need_lo + slack || end < need_hi - slack {
        let needed = format!(
            "the window's instants [{}, {last}] s and the resampler's margin of {margin:.4} s on \
             each side need [{need_lo:.4}, {need_hi:.4}] s, {:.4} s",
            window.t_start,
            need_hi - need_lo
        );
        return if span < need_hi - need_lo - slack {
            err(
                format!("{field}.content"),
                format!(
                    "the record is too short: rows {} to {} at {rate:.6} Hz cover {span:.4} s; {needed}",
                    table.rows[0],
                    table.rows[n - 1]
                ),
            )
        } else {
            err(
                format!("{field}.offset_s"),
                format!(
                    "with offset_s = {offset} the record covers [{first:.4}, {end:.4}] s of the \
                     simulation's clock; {needed}"
                ),
            )
        };
    }

    let omega: Vec<Vec<f64>> = table.columns[1..=spec.omega_bit.names().len()]
        .iter()
        .map(|c| c.iter().map(|v| v * factor).collect())
        .collect();
    let channels = &table.columns[1 + omega.len()..];
    let mut columns: Vec<&[f64]> = omega.iter().map(Vec::as_slice).collect();
    columns.extend(channels.iter().map(Vec::as_slice));
    let instants: Vec<f64> = (0..window.n_t)
        .map(|k| window.t_start + k as f64 * dt)
        .collect();
    let mut resampled = resampler.resample(&columns, first, &instants).into_iter();
    let omega_bit: Vec<Vec<f64>> = resampled.by_ref().take(omega.len()).collect();
    let channels_resampled: Vec<Vec<f64>> = resampled.collect();
    let names = wanted.iter().skip(1).map(|(_, n)| *n);
    for (values, name) in omega_bit.iter().chain(&channels_resampled).zip(names) {
        if values.iter().any(|v| !v.is_finite()) {
            return err(
                format!("{field}.content"),
                format!(
                    "column {name:?}: its values are too large to resample (the weighted sums \
                     overflow)"
                ),
            );
        }
    }
    let mut resampled = channels_resampled.into_iter();
    let mut moments = |logged: &Option<String>| match logged {
        Some(_) => Moments::of(&resampled.next().expect("one series per channel")),
        None => Moments::default(),
    };
    let channels = Channels {
        rop: moments(&spec.rop),
        tob: moments(&spec.tob),
        wob: moments(&spec.wob),
    };
    Ok(Resampled {
        omega_bit,
        channels,
    })
}

/// Replace the `"path"` of every `experiment` record entry of `spec` (a job spec as JSON) by
/// the file's text as `"content"`, the path taken relative to `base_dir` (the job file's
/// directory) unless it is absolute, and kept as the entry's `"source"` (a label the errors
/// name). For the programs that read the user's files before they submit a job
/// (`coordinator local`, the command-line client): the service refuses a `path`. A spec
/// that is not of the expected shape is left as it is, for its parse to name the fault.
///
/// The error names the entry's field (`experiment[1].record.path`) and the file.
pub fn inline_paths(spec: &mut serde_json::Value, base_dir: &Path) -> Result<(), JobError> {
    use serde_json::Value;
    let Some(experiment) = spec.get_mut("experiment") else {
        return Ok(());
    };
    let entries: Vec<(String, &mut Value)> = match experiment {
        Value::Array(list) => list
            .iter_mut()
            .enumerate()
            .map(|(e, v)| (format!("experiment[{e}].record"), v))
            .collect(),
        one @ Value::Object(_) => vec![("experiment.record".to_string(), one)],
        _ => return Ok(()),
    };
    for (field, entry) in entries {
        let Some(record) = entry.get_mut("record").and_then(Value::as_object_mut) else {
            continue;
        };
        let Some(path) = record.get("path") else {
            continue;
        };
        let Some(path) = path.as_str().map(str::to_string) else {
            return err(
                format!("{field}.path"),
                "must be a string: the file's path, relative to the job file's directory",
            );
        };
        if record.contains_key("content") {
            return err(format!("{field}.path"), "give path or content, not both");
        }
        let file = base_dir.join(&path);
        let text = std::fs::read_to_string(&file).map_err(|e| JobError {
            field: format!("{field}.path"),
            message: format!("cannot read {}: {e}", file.display()),
        })?;
        record.remove("path");
        record.insert("content".into(), Value::String(text));
        record
            .entry("source")
            .or_insert_with(|| Value::String(path));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job::{Experiment, JobSpec, PreparedJob};
    use serde_json::{Value, json};

    /// A bit speed known at any time: 10 rad/s and three oscillations of the band and
    /// below 5 Hz (rad/s).
    fn omega(t: f64) -> f64 {
        use crate::math::sin;
        10.0 + 3.0 * sin(2.0 * PI * 0.23 * t + 0.4)
            + 0.8 * sin(2.0 * PI * 1.1 * t + 1.0)
            + 0.1 * sin(2.0 * PI * 4.7 * t)
    }

    /// A CSV of `n` rows at `rate` Hz from the record's t = `t0`: time, the bit speed in rpm
    /// and in Hz, and a TOB column (N m), printed with 17 significant digits.
    fn csv_text(rate: f64, t0: f64, offset: f64, n: usize) -> String {
        let mut s = String::from("# a generated record\ntime_s,bit_rpm,bit_hz,tob\n");
        for k in 0..n {
            let t = t0 + k as f64 / rate;
            let w = omega(t + offset);
            s += &format!(
                "{t:.16e},{:.16e},{:.16e},{:.16e}\n",
                w * 30.0 / PI,
                w / (2.0 * PI),
                2000.0 + w
            );
        }
        s
    }

    /// The job of these tests (a 20 s window of 2 000 samples at 100 Hz) with `record` as
    /// its experiment.
    fn job(record: Value) -> Result<PreparedJob, JobError> {
        let spec = json!({
            "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
            "deltas": [0.05],
            "experiment": record,
            "analysis": {"t_window": [20.0, 40.0], "n_t": 2000, "n_freq": 8,
                         "calibration": false, "likelihood": "learned_summary"},
        });
        JobSpec::from_json(&spec.to_string())?.prepare()
    }

    /// A 137 Hz record from its own t = 0.5 s, offset by 17.3 s: it covers [17.8, 42.8] s.
    fn good() -> Value {
        json!({"record": {"content": csv_text(137.0, 0.5, 17.3, 3426), "time": "time_s",
                          "omega_bit": "bit_rpm", "unit": "rpm", "offset_s": 17.3}})
    }

    fn series(job: &PreparedJob, e: usize) -> &[f64] {
        match &job.experiments[e] {
            Experiment::Series { omega_bit, .. } => omega_bit,
            other => panic!("{other:?}"),
        }
    }

    /// The resampler alone, through a record: at the window's instants the resampled bit
    /// speed is the analytic one to 1e-9 rad/s (measured: about 2e-10), in rpm and in Hz,
    /// comma or tab; two columns are two experiments; the TOB channel's mean is read.
    #[test]
    fn a_record_is_the_analytic_signal_at_the_window_instants() {
        let j = job(good()).unwrap();
        let w = j.window;
        let worst = |s: &[f64]| {
            s.iter()
                .enumerate()
                .map(|(k, v)| (v - omega(w.t_start + k as f64 * w.sample_interval())).abs())
                .fold(0.0, f64::max)
        };
        let e = worst(series(&j, 0));
        eprintln!("largest error at the window's instants: {e:.3e} rad/s");
        assert!(e < 1e-9, "{e:e}");

        let mut two = good();
        two["record"]["omega_bit"] = json!(["bit_rpm", "bit_hz"]);
        two["record"]["unit"] = json!("rpm");
        let j2 = job(two.clone()).unwrap();
        assert_eq!(j2.experiments.len(), 2);
        assert_eq!(series(&j2, 0), series(&j, 0));
        // The second column is in Hz but declared rpm: 2π·60/… smaller.
        assert!((series(&j2, 1)[0] * 60.0 - series(&j, 0)[0]).abs() < 1e-9);
        let mut hz = good();
        hz["record"]["omega_bit"] = json!("bit_hz");
        hz["record"]["unit"] = json!("Hz");
        assert!(worst(series(&job(hz).unwrap(), 0)) < 1e-9);

        let mut tab = good();
        let text = tab["record"]["content"]
            .as_str()
            .unwrap()
            .replace(',', "\t");
        tab["record"]["content"] = json!(text);
        assert_eq!(series(&job(tab.clone()).unwrap(), 0), series(&j, 0));
        tab["record"]["delimiter"] = json!("comma");
        let e = job(tab).unwrap_err();
        assert_eq!(e.field, "experiment.record.time", "{e}");

        let mut tob = good();
        tob["record"]["tob"] = json!("tob");
        let j3 = job(tob).unwrap();
        let Experiment::Series { channels, .. } = &j3.experiments[0] else {
            panic!()
        };
        let mean = 2000.0 + series(&j, 0).iter().sum::<f64>() / 2000.0;
        assert!((channels.tob.mean - mean).abs() < 1e-9, "{channels:?}");
        // Several entries work as a list does.
        let list = job(json!([good(), two])).unwrap();
        assert_eq!(list.experiments.len(), 3);
    }

    /// `"align": "window"` places the first sample one margin before the window: the same
    /// series as the offset that does so.
    #[test]
    fn align_window_is_the_offset_of_one_margin() {
        let r = Resampler::new(137.0, 100.0);
        let offset = 20.0 - r.margin_s() - 0.5;
        let mut aligned = good();
        aligned["record"]["content"] = json!(csv_text(137.0, 0.5, offset, 3000));
        aligned["record"]["offset_s"] = Value::Null;
        aligned["record"]["align"] = json!("window");
        let a = job(aligned.clone()).unwrap();
        let w = a.window;
        let e = series(&a, 0)
            .iter()
            .enumerate()
            .map(|(k, v)| (v - omega(w.t_start + k as f64 * w.sample_interval())).abs())
            .fold(0.0, f64::max);
        assert!(e < 1e-9, "{e:e}");
        // 3 000 rows at 137 Hz cover 21.9 s, and the window with both margins 21.3 s; 2 900
        // rows do not.
        aligned["record"]["content"] = json!(csv_text(137.0, 0.5, offset, 2900));
        let e = job(aligned).unwrap_err();
        assert_eq!(e.field, "experiment.record.content", "{e}");
        assert!(
            e.message.contains("too short") && e.message.contains("rows 3 to 2902"),
            "{e}"
        );
    }

    /// Each fault is refused naming the field, and the row or the column.
    #[test]
    fn every_fault_names_its_row_or_column() {
        let text = good()["record"]["content"].as_str().unwrap().to_string();
        let lines: Vec<&str> = text.lines().collect();
        let with_line = |row: usize, line: &str| {
            let mut l = lines.clone();
            l[row - 1] = line;
            l.join("\n")
        };
        let drop_rows = |from: usize, to: usize| {
            let mut l = lines.clone();
            l.drain(from - 1..to);
            l.join("\n")
        };
        let cell = |row: usize, value: &str| {
            let mut cells: Vec<String> = lines[row - 1].split(',').map(String::from).collect();
            cells[1] = value.into();
            with_line(row, &cells.join(","))
        };
        let time_of = |row: usize| lines[row - 1].split(',').next().unwrap().to_string();
        let repeated = {
            let mut cells: Vec<String> = lines[9].split(',').map(String::from).collect();
            cells[0] = time_of(10);
            with_line(11, &cells.join(","))
        };
        let backwards = {
            let mut cells: Vec<String> = lines[10].split(',').map(String::from).collect();
            cells[0] = time_of(9);
            with_line(11, &cells.join(","))
        };
        let jitter = {
            let mut cells: Vec<String> = lines[99].split(',').map(String::from).collect();
            let t: f64 = cells[0].parse().unwrap();
            cells[0] = format!("{}", t + 0.4 / 137.0);
            with_line(100, &cells.join(","))
        };
        let slow = csv_text(3.0, 0.5, 17.3, 80);
        let patch = |key: &str, v: Value| {
            let mut g = good();
            g["record"][key] = v;
            g
        };
        let cases: Vec<(Value, &str, Vec<&str>)> = vec![
            (
                patch("omega_bit", json!("rpm")),
                "experiment.record.omega_bit",
                vec!["\"rpm\"", "\"bit_rpm\""],
            ),
            (
                patch("time", json!("t")),
                "experiment.record.time",
                vec!["no column \"t\""],
            ),
            (
                patch("tob", json!("torque")),
                "experiment.record.tob",
                vec!["\"torque\""],
            ),
            (
                patch("omega_bit", json!(["bit_rpm", "x"])),
                "experiment.record.omega_bit[1]",
                vec!["\"x\""],
            ),
            (
                patch("content", json!(cell(7, "abc"))),
                "experiment.record.content",
                vec!["row 7", "\"bit_rpm\"", "not a number"],
            ),
            (
                patch("content", json!(cell(8, "NaN"))),
                "experiment.record.content",
                vec!["row 8", "\"bit_rpm\"", "not a finite"],
            ),
            (
                patch("content", json!(cell(9, "inf"))),
                "experiment.record.content",
                vec!["row 9", "not a finite"],
            ),
            (
                patch("content", json!(cell(9, ""))),
                "experiment.record.content",
                vec!["row 9", "empty"],
            ),
            (
                patch("content", json!(with_line(12, "20.0"))),
                "experiment.record.content",
                vec!["row 12", "cell 2"],
            ),
            (
                patch("content", json!(repeated)),
                "experiment.record.content",
                vec!["row 11", "repeats that of row 10"],
            ),
            (
                patch("content", json!(backwards)),
                "experiment.record.content",
                vec!["row 11", "before row 10"],
            ),
            (
                patch("content", json!(drop_rows(500, 502))),
                "experiment.record.content",
                vec!["1 gap", "between rows 499 and 500"],
            ),
            (
                patch("content", json!(jitter)),
                "experiment.record.content",
                vec!["row 100", "uniform"],
            ),
            (
                patch("content", json!(slow)),
                "experiment.record.time",
                vec!["3 Hz", "at least 3.75 Hz"],
            ),
            (
                patch("offset_s", json!(30.0)),
                "experiment.record.offset_s",
                vec!["[30.5", "need [19.3"],
            ),
            (
                patch("unit", json!("deg/s")),
                "experiment.record.unit",
                vec!["\"deg/s\"", "rpm"],
            ),
            (
                patch("delimiter", json!(";")),
                "experiment.record.delimiter",
                vec!["\";\""],
            ),
            (
                patch("align", json!("window")),
                "experiment.record.align",
                vec!["not both"],
            ),
            (
                patch("offset_s", Value::Null),
                "experiment.record.offset_s",
                vec!["missing"],
            ),
            (
                patch("path", json!("data.csv")),
                "experiment.record.path",
                vec!["content"],
            ),
            (
                patch("content", Value::Null),
                "experiment.record.content",
                vec!["missing"],
            ),
            (
                patch("content", json!(drop_rows(4, 3428))),
                "experiment.record.content",
                vec!["1 rows", "at least 2"],
            ),
        ];
        for (spec, field, needles) in cases {
            let e = job(spec.clone()).map(|_| ()).unwrap_err();
            assert_eq!(e.field, field, "{e}");
            for n in needles {
                assert!(e.message.contains(n), "{field}: {n:?} not in {e}");
            }
        }
        // In a list the entry is named; an entry's source is named with the row.
        let mut named = patch("content", json!(cell(7, "abc")));
        named["record"]["source"] = json!("well-7.csv");
        let e = job(json!([good(), named])).unwrap_err();
        assert_eq!(e.field, "experiment[1].record.content", "{e}");
        assert!(e.message.starts_with("well-7.csv, row 7"), "{e}");
        // An unknown field of the record is a parse error, like any other.
        let e = JobSpec::from_json(
            &json!({"model": {"preset": "axial-torsional"},
            "experiment": patch("units", json!("rpm"))})
            .to_string(),
        )
        .unwrap_err();
        assert_eq!(e.field, "experiment.record.units", "{e}");
    }

    /// `inline_paths` puts each path's file into the entry as its content, relative to the
    /// base directory, and names the entry and the file it cannot read.
    #[test]
    fn inline_paths_reads_each_entry_path() {
        let dir = std::env::temp_dir().join(format!("drillid-record-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("data")).unwrap();
        std::fs::write(dir.join("data/r.csv"), "t,w\n0,1\n").unwrap();
        let mut spec = json!({"experiment": [
            {"synthetic": {"delta": 0.05, "seed": 1}},
            {"record": {"path": "data/r.csv", "time": "t"}}]});
        inline_paths(&mut spec, &dir).unwrap();
        let r = &spec["experiment"][1]["record"];
        assert_eq!(r["content"], "t,w\n0,1\n");
        assert_eq!(r["source"], "data/r.csv");
        assert!(r.get("path").is_none());
        let mut one = json!({"experiment": {"record": {"path": "data/missing.csv"}}});
        let e = inline_paths(&mut one, &dir).unwrap_err();
        assert_eq!(e.field, "experiment.record.path");
        assert!(e.message.contains("data/missing.csv"), "{e}");
        let mut both = json!({"experiment": [{"record": {"path": "data/r.csv", "content": "x"}}]});
        assert_eq!(
            inline_paths(&mut both, &dir).unwrap_err().field,
            "experiment[0].record.path"
        );
        // Nothing to do without paths; a spec of another shape is left for its parse.
        let mut none = json!({"experiment": {"series": {}}});
        inline_paths(&mut none, &dir).unwrap();
        assert_eq!(none, json!({"experiment": {"series": {}}}));
        let mut odd = json!([1]);
        inline_paths(&mut odd, &dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Untrusted text: the record's parser and checks on random content.
    mod fuzz {
        use super::super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(256))]
            /// Any text as a record's content is read or refused, never a panic: rows of
            /// random cells (numbers of any size, garbage, quotes, tabs), times in any order;
            /// what is read has the window's length and finite values, what is refused names a
            /// field of the entry; and a good record with a few cells changed.
            #[test]
            fn any_content_is_read_or_refused(
                rows in prop::collection::vec(
                    prop::collection::vec(
                        prop_oneof![
                            prop::num::f64::ANY.prop_map(|v| v.to_string()),
                            (0u32..4000).prop_map(|k| format!("{}", 19.0 + k as f64 / 137.0)),
                            "[ -~\t\"]{0,8}",
                        ],
                        0..4,
                    ),
                    0..60,
                ),
                header in "[a-z_,\t#]{0,12}",
                edits in prop::collection::vec(
                    (0usize..400, 0usize..2, prop_oneof![
                        prop::num::f64::ANY.prop_map(|v| v.to_string()),
                        "[ -~\t\"]{0,8}",
                    ]),
                    0..3,
                ),
            ) {
                let mut content = format!("{header}\ntime_s,bit_rpm\n");
                for r in &rows {
                    content += &r.join(",");
                    content.push('\n');
                }
                let spec = RecordSpec {
                    content: Some(content),
                    path: None,
                    source: None,
                    delimiter: None,
                    time: "time_s".into(),
                    omega_bit: crate::job::Columns::One("bit_rpm".into()),
                    unit: "rpm".into(),
                    rop: None,
                    tob: None,
                    wob: None,
                    offset_s: Some(0.0),
                    align: None,
                };
                let window = Window { t_start: 20.0, t_end: 20.5, n_t: 50 };
                let check = |spec: &RecordSpec| -> Result<(), TestCaseError> {
                    match prepare_record("experiment.record", spec, &window, 1.5) {
                        Ok(r) => {
                            prop_assert!(r.omega_bit.len() == 1 && r.omega_bit[0].len() == 50);
                            prop_assert!(r.omega_bit[0].iter().all(|v| v.is_finite()));
                        }
                        Err(e) => prop_assert!(e.field.starts_with("experiment.record."), "{e}"),
                    }
                    Ok(())
                };
                check(&spec)?;
                // A good record (400 rows at 137 Hz from 19 s) with a few cells changed.
                let mut cells: Vec<[String; 2]> = (0..400)
                    .map(|k| {
                        let t = 19.0 + k as f64 / 137.0;
                        [t.to_string(), (95.0 + crate::math::sin(t)).to_string()]
                    })
                    .collect();
                for (row, column, value) in &edits {
                    cells[*row][*column] = value.clone();
                }
                let mut content = String::from("time_s,bit_rpm\n");
                for [t, w] in &cells {
                    content += &format!("{t},{w}\n");
                }
                let edited = RecordSpec { content: Some(content), ..spec.clone() };
                if edits.is_empty() {
                    let outcome = prepare_record("experiment.record", &edited, &window, 1.5);
                    prop_assert!(outcome.is_ok(), "{outcome:?}");
                }
                check(&edited)?;
            }
        }
    }
}
