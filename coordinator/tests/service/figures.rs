//! The figures' renderer. `figures::write_all` on the result of a tiny real
//! identification (`shared::identification::identify`: axial-torsional, Δt = 1 ms,
//! 40 s, three δ, a synthetic experiment, the calibration on): every figure is written,
//! each file is a well-formed SVG document with data in it, and writing twice gives the
//! same bytes.
//! And the defects a chart must not have: a NaN bridged by a line, a legend without a
//! cap, colours that repeat, log ticks between decades, and an L(δ) flattened by one
//! point far below its maximum (it is clipped and marked with its value instead).
//! `DRILLID_FIGURE_DIR=DIR` keeps the SVG files to look at.

use crate::common;

use std::collections::BTreeSet;

use common::TempDir;
use shared::identification::IdentificationResult;
use shared::job::JobSpec;

const JOB: &str = r#"{"name": "figures",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
  "deltas": [0.03, 0.06, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 7}},
  "sampling": {"batch_size": 2, "min_realizations": 4, "max_realizations": 6, "window": 1, "tol": 0.5},
  "analysis": {"t_window": [20.0, 40.0], "n_t": 2000, "n_freq": 8}}"#;

fn result() -> IdentificationResult {
    let spec = JobSpec::from_json(JOB).unwrap();
    shared::identification::identify(&spec, 2, &mut |_| {}).unwrap()
}

/// The element names of an XML document, checked on the way: one root element, every
/// tag closed in order, attributes quoted, `&` only in an entity, no text outside the
/// root. Panics with the offset of the first fault.
fn elements(doc: &str) -> Vec<String> {
    let mut names = Vec::new();
    let mut open: Vec<String> = Vec::new();
    let mut roots = 0;
    let mut rest = doc;
    let mut at = 0;
    while !rest.is_empty() {
        let Some(lt) = rest.find('<') else {
            assert!(rest.trim().is_empty(), "text after the root at {at}");
            break;
        };
        let text = &rest[..lt];
        assert!(
            !open.is_empty() || text.trim().is_empty(),
            "text outside the root at {at}"
        );
        check_entities(text, at);
        let gt = rest[lt..]
            .find('>')
            .unwrap_or_else(|| panic!("unclosed tag at {}", at + lt))
            + lt;
        let tag = &rest[lt + 1..gt];
        if let Some(name) = tag.strip_prefix('/') {
            let top = open
                .pop()
                .unwrap_or_else(|| panic!("</{name}> closes nothing"));
            assert_eq!(top, name.trim(), "tags cross at {}", at + lt);
        } else {
            let self_closing = tag.ends_with('/');
            let body = tag.trim_end_matches('/');
            let name = body
                .split_whitespace()
                .next()
                .unwrap_or_default()
                .to_string();
            assert!(
                !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric()),
                "tag {tag:?} at {}",
                at + lt
            );
            check_attributes(&body[name.len()..], at + lt);
            if open.is_empty() {
                roots += 1;
            }
            names.push(name.clone());
            if !self_closing {
                open.push(name);
            }
        }
        at += gt + 1;
        rest = &rest[gt + 1..];
    }
    assert!(open.is_empty(), "unclosed elements {open:?}");
    assert_eq!(roots, 1, "one root element");
    names
}

/// `name="value"` pairs, the values free of `<` and of a bare `&`.
fn check_attributes(mut attrs: &str, at: usize) {
    loop {
        attrs = attrs.trim_start();
        if attrs.is_empty() {
            return;
        }
        let eq = attrs
            .find("=\"")
            .unwrap_or_else(|| panic!("an attribute without a quoted value at {at}: {attrs}"));
        let name = &attrs[..eq];
        assert!(
            name.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == ':'),
            "attribute {name:?} at {at}"
        );
        let value_end = attrs[eq + 2..]
            .find('"')
            .unwrap_or_else(|| panic!("an unterminated value at {at}"))
            + eq
            + 2;
        let value = &attrs[eq + 2..value_end];
        assert!(!value.contains('<'), "'<' in an attribute at {at}");
        check_entities(value, at);
        attrs = &attrs[value_end + 1..];
    }
}

fn check_entities(text: &str, at: usize) {
    for (k, _) in text.match_indices('&') {
        let entity = &text[k..];
        assert!(
            ["&amp;", "&lt;", "&gt;", "&quot;", "&apos;"]
                .iter()
                .any(|e| entity.starts_with(e)),
            "a bare '&' at {}",
            at + k
        );
    }
}

#[test]
fn every_figure_is_written_well_formed_and_the_same_twice() {
    let result = result();
    assert!(result.calibration.is_some(), "the calibration is on");
    // To look at them (or compare them with another build's).
    if let Some(dir) = std::env::var_os("DRILLID_FIGURE_DIR") {
        let dir = std::path::Path::new(&dir);
        coordinator::figures::write_all(&result, dir).expect("writing the figures");
        std::fs::write(
            dir.join("result.json"),
            serde_json::to_string(&result).unwrap(),
        )
        .expect("writing the result");
    }
    let (a, b) = (TempDir::new("figures-a"), TempDir::new("figures-b"));
    let written = coordinator::figures::write_all(&result, &a.0).unwrap();
    let again = coordinator::figures::write_all(&result, &b.0).unwrap();
    let names: BTreeSet<String> = written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    let expected: BTreeSet<String> = [
        "fig1a-bit-displacement.svg",
        "fig1b-axial-speed.svg",
        "fig2a-bit-rotation-speed.svg",
        "fig2b-spectrum-deterministic.svg",
        "fig3a-convergence.svg",
        "fig3b-likelihood.svg",
        "fig4a-realizations.svg",
        "fig4b-coefficient-of-variation.svg",
        "fig5-spectrum-envelope.svg",
        "fig6-calibration.svg",
        "fig6b-spread-and-floor.svg",
        "fig7-likelihood-terms.svg",
    ]
    .into_iter()
    .map(String::from)
    .collect();
    assert_eq!(names, expected);
    assert_eq!(written.len(), expected.len(), "each file once");
    let on_disk: BTreeSet<String> = std::fs::read_dir(&a.0)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(on_disk, expected, "nothing else in the directory");

    for (path, twin) in written.iter().zip(&again) {
        let name = path.file_name().unwrap().to_string_lossy();
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(
            bytes,
            std::fs::read(twin).unwrap(),
            "{name}: not deterministic"
        );
        let svg = String::from_utf8(bytes).unwrap();
        assert!(
            svg.starts_with("<svg ") && svg.ends_with("</svg>\n"),
            "{name}"
        );
        assert!(
            svg.contains(r#"xmlns="http://www.w3.org/2000/svg""#),
            "{name}"
        );
        let elements = elements(&svg);
        assert_eq!(elements[0], "svg", "{name}");
        for bad in ["NaN", "inf"] {
            assert!(!svg.contains(bad), "{name}: {bad}");
        }
        // Data, not only a frame: a line or marks per chart, cells for the heat map.
        let marks = elements
            .iter()
            .filter(|e| ["polyline", "circle"].contains(&e.as_str()))
            .count();
        if name == "fig6-calibration.svg" {
            assert_eq!(svg.matches(r#"class="cell""#).count(), 9, "{name}");
        } else {
            assert!(marks > 0, "{name}: no data drawn");
        }
    }
}

use coordinator::figures::{Chart, MAX_LEGEND_ROWS, Series, render};

/// The `points` attribute of every polyline, as (x, y) pairs.
fn polylines(svg: &str) -> Vec<Vec<(f64, f64)>> {
    svg.split("<polyline ")
        .skip(1)
        .map(|p| {
            let points = p
                .split("points=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap();
            points
                .split_whitespace()
                .map(|xy| {
                    let (x, y) = xy.split_once(',').unwrap();
                    (x.parse().unwrap(), y.parse().unwrap())
                })
                .collect()
        })
        .collect()
}

/// The texts of the elements of class `class`.
/// Write `svg` as `DRILLID_FIGURE_DIR/name` when that is set (to look at it).
fn keep(name: &str, svg: &str) {
    if let Some(dir) = std::env::var_os("DRILLID_FIGURE_DIR") {
        std::fs::write(std::path::Path::new(&dir).join(name), svg).expect("writing the figure");
    }
}

fn texts_of(svg: &str, class: &str) -> Vec<String> {
    svg.split(&format!("class=\"{class}\""))
        .skip(1)
        .map(|t| {
            let after = &t[t.find('>').unwrap() + 1..];
            after[..after.find("</text>").unwrap()].to_string()
        })
        .collect()
}

#[test]
fn a_nan_breaks_the_line_into_runs() {
    let x: Vec<f64> = (0..9).map(f64::from).collect();
    let y = [1.0, 2.0, 3.0, f64::NAN, 5.0, 6.0, f64::NAN, f64::NAN, 9.0];
    let svg = render(&Chart::new("gaps", "x", "y", vec![Series::new("", &x, &y)]));
    keep("nan-gaps.svg", &svg);
    let lines = polylines(&svg);
    assert_eq!(lines.len(), 2, "{svg}");
    assert_eq!(lines[0].len(), 3);
    assert_eq!(lines[1].len(), 2);
    // No segment spans a gap: the first run ends left of the second's start.
    assert!(lines[0].last().unwrap().0 < lines[1][0].0);
    // The lone point after the second gap is a dot.
    assert_eq!(svg.matches("<circle").count(), 1);
    assert!(!svg.contains("NaN"));
}

#[test]
fn the_legend_is_capped_and_forty_series_have_forty_colours() {
    let x = [0.0, 1.0];
    let series: Vec<Series> = (0..40)
        .map(|k| {
            let v = f64::from(k);
            Series::new(format!("δ = {:.3}", 0.001 * (v + 1.0)), &x, &[v, v + 1.0])
        })
        .collect();
    let chart = Chart {
        ordered: true,
        ..Chart::new("many", "x", "y", series)
    };
    let svg = render(&chart);
    keep("forty-series.svg", &svg);
    let entries = texts_of(&svg, "legend-entry");
    assert_eq!(entries.len(), MAX_LEGEND_ROWS - 1, "{entries:?}");
    assert_eq!(entries[0], "δ = 0.001", "the family's first member");
    assert_eq!(entries.last().unwrap(), "δ = 0.040", "and its last");
    assert_eq!(
        texts_of(&svg, "legend-more"),
        vec![format!("… and {} more", 40 - (MAX_LEGEND_ROWS - 1))]
    );
    let strokes: std::collections::BTreeSet<&str> = svg
        .split("<polyline ")
        .skip(1)
        .map(|p| {
            p.split("stroke=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap()
        })
        .collect();
    assert_eq!(strokes.len(), 40, "colours repeat: {strokes:?}");
    // Ten unordered series keep the categorical colours; a short legend stays inside.
    let few = render(&Chart::new(
        "few",
        "x",
        "y",
        (0..3)
            .map(|k| Series::new(format!("s{k}"), &x, &[0.0, 1.0]))
            .collect(),
    ));
    assert_eq!(texts_of(&few, "legend-entry").len(), 3);
    assert!(texts_of(&few, "legend-more").is_empty());
}

#[test]
fn log_ticks_are_whole_decades() {
    for (lo, hi) in [(0.003, 0.5), (0.7, 40.0), (1e-9, 1e9), (0.2, 0.3)] {
        let x = [0.0, 1.0, 2.0];
        let chart = Chart {
            log_y: true,
            ..Chart::new(
                "log",
                "x",
                "y",
                vec![Series::new("", &x, &[lo, (lo * hi).sqrt(), hi])],
            )
        };
        let svg = render(&chart);
        let ticks = texts_of(&svg, "y-tick");
        assert!(ticks.len() >= 2, "{lo} … {hi}: {ticks:?}");
        for t in &ticks {
            let exponent = t.strip_prefix("1e").unwrap_or_else(|| panic!("{t}"));
            assert!(exponent.parse::<i32>().is_ok(), "{lo} … {hi}: tick {t}");
        }
    }
}

#[test]
fn the_likelihood_curve_clips_a_far_point_and_marks_it() {
    let mut result = result();
    let n = result.curve.len();
    assert_eq!(n, 3);
    // Four more δ near the maximum, and one far below it: δ = 0.01 at −46 000.
    let top = result.curve[1].log_likelihood;
    let mut curve = Vec::new();
    for (k, (delta, drop)) in [
        (0.01, f64::NAN),
        (0.02, 25.0),
        (0.04, 12.0),
        (0.05, 3.0),
        (0.06, 0.0),
        (0.07, 2.0),
        (0.08, 6.0),
        (0.09, 15.0),
    ]
    .into_iter()
    .enumerate()
    {
        let mut p = result.curve[k.min(n - 1)].clone();
        p.delta = delta;
        p.log_likelihood = if k == 0 { -46_000.0 } else { top - drop };
        curve.push(p);
    }
    result.curve = curve;
    let figures = coordinator::figures::figures(&result);
    let fig3b = figures
        .iter()
        .find(|f| f.name == "fig3b-likelihood")
        .expect("fig3b")
        .svg();
    keep("fig3b-far-point.svg", &fig3b);
    assert_eq!(fig3b.matches(r#"class="clipped""#).count(), 1, "{fig3b}");
    assert!(
        fig3b.contains(">-46000</text>"),
        "the clipped value is written"
    );
    assert!(fig3b.contains("below the axis"), "and the legend says so");
    // The axis spans the points near the maximum, not −46 000.
    let ticks: Vec<f64> = texts_of(&fig3b, "y-tick")
        .iter()
        .map(|t| t.parse().unwrap())
        .collect();
    let span = ticks.last().unwrap() - ticks[0];
    assert!(span < 300.0, "ticks {ticks:?}");
    assert!(ticks[0] > top - 300.0, "ticks {ticks:?}");
    // The seven other points are drawn where they are, with a marker each.
    assert_eq!(fig3b.matches("<circle").count(), 7, "{fig3b}");
    // Without a far point nothing is clipped.
    result.curve[0].log_likelihood = top - 55.0;
    let plain = coordinator::figures::figures(&result)
        .into_iter()
        .find(|f| f.name == "fig3b-likelihood")
        .unwrap()
        .svg();
    assert!(!plain.contains(r#"class="clipped""#));
}
