//! The lateral figures of a run with bending planes (the `seed` preset; docs/result.md,
//! "lateral"): the whirl orbit near the bit and at the stabilizer inside the borehole
//! circle, the envelope max r/r_g along the string, and the wall's contact force
//! against time. They draw a record as the figures keep it
//! ([`shared::model::lateral::LateralRecord::decimated`]: every 10th displacement, the
//! largest force of each 10 samples) and name in their titles what the summary found.

use shared::model::lateral::{LateralRecord, LateralSummary, Station, Whirl, WhirlDirection};

use super::chart::{Chart, Series, label};

/// Points of the drawn borehole circle.
const CIRCLE_POINTS: usize = 361;

/// The lateral charts: `fig8a-whirl-near-bit`, `fig8b-whirl-stabilizer`,
/// `fig9-lateral-envelope`, `fig10-contact-force`. `time` is the record's (decimated)
/// time axis.
pub fn charts(
    lateral: &LateralRecord,
    summary: &LateralSummary,
    time: &[f64],
) -> Vec<(&'static str, Chart)> {
    let mut out = Vec::new();
    for (name, station) in [
        ("fig8a-whirl-near-bit", "near_bit"),
        ("fig8b-whirl-stabilizer", "stabilizer"),
    ] {
        if let Some(s) = lateral.stations.iter().find(|s| s.name == station) {
            let w = summary.whirl.iter().find(|w| w.station == station);
            out.push((name, orbit(s, w, time)));
        }
    }
    out.push(("fig9-lateral-envelope", envelope(lateral, summary)));
    out.push(("fig10-contact-force", contact_force(lateral, summary, time)));
    out
}

/// How a station is named in a title.
fn place(s: &Station) -> String {
    let what = match s.name.as_str() {
        "near_bit" => "near the bit",
        "stabilizer" => "at the stabilizer",
        "observe" => "at the observation point",
        other => other,
    };
    format!("{what} (x = {} m)", label(s.x))
}

/// The whirl in words: "forward whirl at 0.93 Ω (circularity 0.8)", "no whirl (circularity 0.001)".
fn whirl_phrase(w: &Whirl) -> String {
    match w.direction {
        WhirlDirection::Forward | WhirlDirection::Backward => format!(
            "{} whirl at {} Ω (circularity {})",
            if w.direction == WhirlDirection::Forward {
                "forward"
            } else {
                "backward"
            },
            label(w.rate_over_omega.abs()),
            label(w.circularity)
        ),
        WhirlDirection::None => format!("no whirl (circularity {})", label(w.circularity)),
    }
}

/// The orbit (u_y, u_z) in mm over the window, inside the borehole circle r = r_g, on
/// axes of equal scale.
fn orbit(s: &Station, w: Option<&Whirl>, time: &[f64]) -> Chart {
    let mm = |v: &[f64]| v.iter().map(|x| 1e3 * x).collect::<Vec<f64>>();
    let g = 1e3 * s.gap;
    let (cy, cz): (Vec<f64>, Vec<f64>) = (0..CIRCLE_POINTS)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / (CIRCLE_POINTS - 1) as f64;
            (g * a.cos(), g * a.sin())
        })
        .unzip();
    let span = match (time.first(), time.last()) {
        (Some(a), Some(b)) => format!("orbit, t = {} … {} s", label(*a), label(*b)),
        _ => "orbit".into(),
    };
    // The wall's scale can leave a small orbit a dot: its size in words.
    let r_max = s.r.iter().copied().fold(0.0, f64::max);
    let span = format!(
        "{span}, max r = {} mm ({} r_g)",
        label(1e3 * r_max),
        label(r_max / s.gap)
    );
    let title = match w {
        Some(w) => format!("Whirl {}: {}", place(s), whirl_phrase(w)),
        None => format!("Whirl {}", place(s)),
    };
    Chart {
        equal_aspect: true,
        ..Chart::new(
            &title,
            "u_y (mm)",
            "u_z (mm)",
            vec![
                Series::new(span, &mm(&s.u_y), &mm(&s.u_z)),
                Series::new(format!("borehole wall, r_g = {} mm", label(g)), &cy, &cz).dashed(),
            ],
        )
    }
}

/// max_t r(x, t)/r_g(x) along the string, with the wall (1) and the stabilizer marked.
fn envelope(l: &LateralRecord, summary: &LateralSummary) -> Chart {
    let ends = [
        l.node_x.first().copied().unwrap_or(0.0),
        l.node_x.last().copied().unwrap_or(1.0),
    ];
    let mut stabilizer: Vec<Series> = l
        .stations
        .iter()
        .filter(|s| s.name == "stabilizer")
        .filter_map(|s| {
            let v = *l.envelope.get(s.node)?;
            Some(Series::new(
                format!("stabilizer, x = {} m", label(s.x)),
                &[s.x],
                &[v],
            ))
        })
        .collect();
    let mut series = vec![
        Series::new("max over the window", &l.node_x, &l.envelope),
        Series::new("wall (r = r_g)", &ends, &[1.0, 1.0]).dashed(),
    ];
    series.append(&mut stabilizer);
    Chart::new(
        &format!(
            "Lateral envelope: max r/r_g = {} at x = {} m",
            label(summary.max_r_over_gap),
            label(summary.max_r_over_gap_x)
        ),
        "x (m)",
        "max r / r_g",
        series,
    )
}

/// The normal force summed over the string against time (the largest of each run of
/// kept samples).
fn contact_force(l: &LateralRecord, summary: &LateralSummary, time: &[f64]) -> Chart {
    let n = time.len().min(l.contact_force.len());
    let kn: Vec<f64> = l.contact_force[..n].iter().map(|f| 1e-3 * f).collect();
    let title = if summary.impacts == 0 && summary.max_contact_force == 0.0 {
        "Wall contact force: the string never touches the wall".to_string()
    } else {
        format!(
            "Wall contact force: {} impacts, contact at {} % of the samples, max {} kN over the steps",
            summary.impacts,
            label(100.0 * summary.contact_fraction),
            label(1e-3 * summary.max_contact_force)
        )
    };
    Chart::new(
        &title,
        "t (s)",
        "Σ F_n (kN)",
        vec![Series::new("", &time[..n], &kn)],
    )
}
