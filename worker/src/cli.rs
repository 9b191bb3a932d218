//! `worker simulate`, `worker modes` and `worker params`: the model on this machine, no
//! coordinator. They go through the same `shared` code as a job.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use std::collections::BTreeMap;
use std::time::Instant;

use shared::model::Model;
use shared::model::lateral::LateralSummary;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::realization::RunFile;
use shared::model::window::Window;
use shared::random::realization_matrix;
use shared::random::sg_plus::Dispersion;
use shared::random::streams::Domain;
use shared::stats::spectrum::SpectrumPlan;

use crate::runner::RunArgs;

#[derive(Parser, Debug)]
#[command(
    name = "worker",
    version,
    about = "drillid worker: simulate drill-string realizations",
    args_conflicts_with_subcommands = true
)]
/// The command line of `worker`: a subcommand, or the options of the pull loop.
pub struct Cli {
    /// The tool to run on this machine; none runs the pull loop of `--coordinator`.
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Options of the pull loop (without a subcommand).
    #[command(flatten)]
    pub run: RunArgs,
}

/// The subcommands of `worker`: the model on this machine, no coordinator.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Simulate one realization and print a one-line JSON summary of the window.
    Simulate(SimulateArgs),
    /// Print the natural frequencies (Hz) of the reduced basis by family, as JSON.
    Modes(ModesArgs),
    /// List every model parameter with its unit, default and meaning.
    Params(ParamsArgs),
}

/// Options of `worker params`.
#[derive(Args, Debug)]
pub struct ParamsArgs {
    /// The defaults of this preset (axial-torsional or seed; both share one table).
    #[arg(long, default_value = "axial-torsional", value_parser = preset)]
    pub preset: Preset,
    /// Print JSON (an array of {name, unit, default, meaning}) instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The model of `worker simulate` and `worker modes`: a preset and its overrides.
#[derive(Args, Debug)]
pub struct ModelArgs {
    /// Model preset: axial-torsional or seed.
    #[arg(long, value_parser = preset)]
    pub preset: Preset,
    /// Override one model parameter, e.g. --param f_c=90000 (repeatable).
    #[arg(long = "param", value_name = "KEY=VALUE", value_parser = assignment)]
    pub params: Vec<Assignment>,
}

/// Options of `worker simulate`.
#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// The model to simulate.
    #[command(flatten)]
    pub model: ModelArgs,
    /// Dispersion δ of the random bit–rock law; 0 is the deterministic model.
    #[arg(long, allow_negative_numbers = true, value_parser = delta)]
    pub delta: f64,
    /// Seed of the realization streams (a job's sampling.seed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Realization index i.
    #[arg(long, default_value_t = 0)]
    pub realization: u64,
    /// Observation window T_I,T_F in seconds (sampled at 100 Hz).
    #[arg(long, value_name = "T_I,T_F", default_value = "150,250", value_parser = window)]
    pub window: WindowArg,
    /// Write the time series and the spectrum as JSON to this file.
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
}

/// Options of `worker modes`.
#[derive(Args, Debug)]
pub struct ModesArgs {
    /// The model whose modes are printed.
    #[command(flatten)]
    pub model: ModelArgs,
}

/// The sample rate of `worker simulate`'s window (the seed's 100 Hz).
const SAMPLE_RATE_HZ: f64 = 100.0;

/// `--preset`: a preset's name.
fn preset(text: &str) -> Result<Preset, String> {
    Preset::parse(text).map_err(|e| e.to_string())
}

/// One `--param KEY=VALUE`. The name is checked against the table when the model is
/// built (the message then points to `worker params`).
#[derive(Clone, Debug, PartialEq)]
pub struct Assignment {
    /// The parameter's name (KEY).
    pub name: String,
    /// The value given to it (VALUE), in the parameter's unit.
    pub value: ParamValue,
}

fn assignment(text: &str) -> Result<Assignment, String> {
    let (name, value) = ModelParams::parse_assignment(text).map_err(|e| e.to_string())?;
    Ok(Assignment { name, value })
}

/// `--delta`: 0 (the deterministic model) or a dispersion of the SG+ ensemble.
fn delta(text: &str) -> Result<f64, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|e| format!("delta: '{text}' is not a number ({e})"))?;
    if value != 0.0 {
        Dispersion::new(value).map_err(|e| e.to_string())?;
    }
    Ok(value)
}

/// `--window T_I,T_F`: an observation window in seconds, T_I < T_F.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowArg {
    /// T_I: the start of the window (s).
    pub start: f64,
    /// T_F: the end of the window (s).
    pub end: f64,
}

fn window(text: &str) -> Result<WindowArg, String> {
    let expected =
        || format!("expected T_I,T_F in seconds with T_I < T_F (e.g. 150,250), got '{text}'");
    let (a, b) = text.split_once(',').ok_or_else(expected)?;
    let seconds = |part: &str, name: &str| {
        part.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("bad {name} '{part}': {}", expected()))
    };
    let (start, end) = (seconds(a, "T_I")?, seconds(b, "T_F")?);
    if start >= end {
        return Err(expected());
    }
    Ok(WindowArg { start, end })
}

fn build_model(args: &ModelArgs) -> Result<Model> {
    let overrides: BTreeMap<String, ParamValue> = args
        .params
        .iter()
        .map(|a| (a.name.clone(), a.value.clone()))
        .collect();
    let params = ModelParams::for_preset(args.preset, &overrides)?;
    Ok(Model::new(args.preset, params)?)
}

/// `worker simulate`: one realization over the window, its summary as one JSON line on
/// stdout, and with `--out` the time series and the spectrum in a file.
pub fn simulate(args: &SimulateArgs) -> Result<()> {
    let WindowArg { start: ti, end: tf } = args.window;
    let model = build_model(&args.model)?;
    let n_t = ((tf - ti) * SAMPLE_RATE_HZ).round();
    if !(n_t >= 1.0 && n_t.is_finite()) {
        bail!("--window: {ti},{tf} holds no sample at {SAMPLE_RATE_HZ} Hz");
    }
    let window = Window {
        t_start: ti,
        t_end: tf,
        n_t: n_t as usize,
    };
    window
        .steps(model.params.t_end, model.params.dt)
        .context("--window")?;
    let delta = if args.delta == 0.0 {
        None
    } else {
        Some(Dispersion::new(args.delta).context("--delta")?)
    };
    let g = realization_matrix(delta, Domain::Simulation, args.seed, args.realization);
    let started = Instant::now();
    // As a job's task does: a history whose solve fails is re-run at a finer step.
    let (sim, refined_dt) = model.simulate_refined(g, &window)?;
    let wall_s = started.elapsed().as_secs_f64();
    let stick = sim.record.sticks();
    let plan = SpectrumPlan::new(window.n_t, window.sample_rate(), (0.0, 1.5), 250)?;
    let spectrum = plan.modulus(&sim.record.omega_bit)?;
    let freqs = plan.frequencies();
    let r = &sim.record;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let peak_hz = freqs
        .iter()
        .zip(&spectrum)
        .filter(|(f, _)| **f > 0.05)
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(f, _)| *f);
    let mut summary = serde_json::json!({
        "preset": model.preset.name(),
        "delta": args.delta,
        "seed": args.seed,
        "realization": args.realization,
        "window": [ti, tf],
        "mean_omega_bit": mean(&r.omega_bit),
        "min_omega_bit": r.omega_bit.iter().copied().fold(f64::INFINITY, f64::min),
        "max_omega_bit": r.omega_bit.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        "mean_wob": mean(&r.wob),
        "mean_rop": mean(&r.rop),
        "peak_hz": peak_hz,
        "conv": sim.conv,
        "refined_dt": refined_dt,
        "stick": stick,
        "g": sim.g,
        "n_modes": model.n_modes(),
        "n_steps": sim.stats.n_steps,
        "n_halvings": sim.stats.n_halvings,
        "newton_iterations": sim.stats.newton_iterations,
        "fixed_point_iterations": sim.stats.fixed_point_iterations,
        "fixed_point_failures": sim.stats.fixed_point_failures,
        "wall_s": wall_s,
        "us_per_step": 1e6 * wall_s / sim.stats.n_steps.max(1) as f64,
    });
    if let Some(lateral) = &r.lateral {
        add_lateral_summary(
            &mut summary,
            &lateral.summary(window.sample_interval(), model.params.omega),
        );
    }
    println!("{summary}");
    if let Some(path) = &args.out {
        let full = RunFile {
            summary,
            params: model.params.to_map(),
            record: sim.record,
            frequencies_hz: freqs.to_vec(),
            spectrum,
        };
        // Through a `Value`, whose objects keep their keys sorted: the file's bytes are
        // what they were before `RunFile` named its layout.
        std::fs::write(path, serde_json::to_vec(&serde_json::to_value(&full)?)?)
            .with_context(|| format!("--out {}", path.display()))?;
    }
    Ok(())
}

/// The lateral fields of the summary (docs/result.md, "lateral"), flat beside the
/// others: where the string comes nearest the wall, how often and how hard it touches
/// it, and the whirl near the bit (then every station's, in `whirl_by_station`).
fn add_lateral_summary(summary: &mut serde_json::Value, l: &LateralSummary) {
    let near_bit = l.whirl.first();
    let fields = serde_json::json!({
        "max_r_over_gap": l.max_r_over_gap,
        "max_r_over_gap_x": l.max_r_over_gap_x,
        "contact_fraction": l.contact_fraction,
        "impacts": l.impacts,
        "max_contact_force": l.max_contact_force,
        "whirl": near_bit.map(|w| w.direction),
        "whirl_rate_over_omega": near_bit.map(|w| w.rate_over_omega),
        "whirl_circularity": near_bit.map(|w| w.circularity),
        "whirl_by_station": l.whirl,
    });
    if let (Some(out), serde_json::Value::Object(add)) = (summary.as_object_mut(), fields) {
        out.extend(add);
    }
}

/// `worker params`: the parameter table, the defaults resolved for the preset.
pub fn params(args: &ParamsArgs) -> Result<()> {
    let defaults = ModelParams::for_preset(args.preset, &BTreeMap::new())?;
    let rows: Vec<serde_json::Value> = ModelParams::TABLE
        .iter()
        .map(|p| {
            serde_json::json!({
                "name": p.name,
                "unit": p.unit,
                "default": defaults.get(p.name).unwrap_or(p.default),
                "meaning": p.meaning,
            })
        })
        .collect();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    let width = ModelParams::TABLE
        .iter()
        .map(|p| p.name.len())
        .max()
        .unwrap_or(4);
    println!(
        "{:<width$}  {:<8}  {:>12}  meaning",
        "name", "unit", "default"
    );
    for p in ModelParams::TABLE {
        let value = defaults.get(p.name).unwrap_or(p.default);
        println!(
            "{:<width$}  {:<8}  {:>12}  {}",
            p.name, p.unit, value, p.meaning
        );
    }
    Ok(())
}

/// `worker modes`: the natural frequencies (Hz) of the reduced basis by family, as JSON.
pub fn modes(args: &ModesArgs) -> Result<()> {
    let model = build_model(&args.model)?;
    println!("{}", serde_json::to_string_pretty(&model.mode_report())?);
    Ok(())
}
