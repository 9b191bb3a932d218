//! `coordinator figures --png` as a user runs it (docs/api.md, "Figures as PNG"): a PNG
//! beside every SVG, of the SVG's size times `--png-scale`, the same bytes twice and
//! through both ways to the figures (a saved result offline, a done job of a real
//! coordinator); a bad scale, an `--out` that is a file and a PNG that cannot be
//! written are refused with a message naming them, exit non-zero.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use drillid_tests::{Coordinator, TempDir, Worker};

use crate::local::LOCAL as SPEC;
use crate::service::{bins, follow};

/// A saved result (docs/validation/): its ten figures are line charts, log axes,
/// markers and dashes; the job of [`a_job_s_pngs_are_the_offline_ones`] adds the
/// calibration's heat map.
fn saved_result() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/validation/seed-delta-0.06-result.json")
}

fn coordinator(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(bins().coordinator)
        .args(args)
        .env_remove("DRILLID_WORKER_BIN")
        .env_remove("DRILLID_URL")
        .env_remove("DRILLID_TOKEN_FILE")
        .env_remove("DRILLID_CLIENT_TOKEN")
        .env_remove("RUST_LOG")
        .output()
        .expect("the coordinator runs")
}

fn figures_png(result: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "figures".as_ref(),
        result.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--png".as_ref(),
    ];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    coordinator(&args)
}

/// The names (without extension) of a directory's files ending in `.EXT`.
fn stems(dir: &Path, ext: &str) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            name.strip_suffix(&format!(".{ext}")).map(str::to_string)
        })
        .collect()
}

/// The `width="…" height="…"` of an SVG's root element.
fn svg_size(svg: &str) -> (f64, f64) {
    let root = &svg[..svg.find('>').expect("a root element")];
    let attr = |name: &str| -> f64 {
        let from = root.find(&format!(" {name}=\"")).expect(name) + name.len() + 3;
        root[from..from + root[from..].find('"').unwrap()]
            .parse()
            .expect(name)
    };
    (attr("width"), attr("height"))
}

/// Width and height of a PNG, decoded whole by the `png` crate (every chunk's CRC and
/// the image data are read, not only the header).
fn decoded_size(bytes: &[u8]) -> (u32, u32) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .expect("a PNG header");
    let mut pixels = vec![0; reader.output_buffer_size().expect("a size")];
    let info = reader.next_frame(&mut pixels).expect("the image data");
    assert_eq!(info.color_type, png::ColorType::Rgba);
    (info.width, info.height)
}

fn stderr(run: &Output) -> String {
    String::from_utf8_lossy(&run.stderr).into_owned()
}

#[test]
fn a_png_of_every_figure_at_its_scale_the_same_bytes_twice() {
    let dir = TempDir::new("png");
    let result = saved_result();
    let (first, second, small) = (
        dir.path().join("first"),
        dir.path().join("second"),
        dir.path().join("small"),
    );
    let run = figures_png(&result, &first, &[]);
    assert!(run.status.success(), "{}", stderr(&run));
    let svgs = stems(&first, "svg");
    assert_eq!(svgs.len(), 10, "{svgs:?}");
    assert_eq!(stems(&first, "png"), svgs, "a PNG for every SVG");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        stdout.contains(&format!("figures: {} PNG files in", svgs.len()))
            && stdout.contains("DejaVu Sans"),
        "{stdout}"
    );
    for name in &svgs {
        let svg = std::fs::read_to_string(first.join(format!("{name}.svg"))).unwrap();
        let (w, h) = svg_size(&svg);
        let png = std::fs::read(first.join(format!("{name}.png"))).unwrap();
        assert_eq!(
            decoded_size(&png),
            ((w * 2.0).round() as u32, (h * 2.0).round() as u32),
            "{name}: the default scale is 2"
        );
    }

    // Again, into another directory: the same bytes, file by file.
    let run = figures_png(&result, &second, &[]);
    assert!(run.status.success(), "{}", stderr(&run));
    for name in &svgs {
        let file = format!("{name}.png");
        assert!(
            std::fs::read(first.join(&file)).unwrap() == std::fs::read(second.join(&file)).unwrap(),
            "{file} differs between two runs"
        );
    }

    // --png-scale 0.5: a quarter of the pixels, and other bytes (the control of the
    // comparison above).
    let run = figures_png(&result, &small, &["--png-scale", "0.5"]);
    assert!(run.status.success(), "{}", stderr(&run));
    let likelihood = std::fs::read(small.join("fig3b-likelihood.png")).unwrap();
    assert_eq!(decoded_size(&likelihood), (380, 220));
    assert!(likelihood != std::fs::read(first.join("fig3b-likelihood.png")).unwrap());
}

#[test]
fn bad_scales_and_unwritable_places_are_refused() {
    let dir = TempDir::new("png-bad");
    let result = saved_result();
    let out = dir.path().join("out");
    for (extra, says) in [
        (&["--png-scale", "0"][..], "out of range"),
        (&["--png-scale", "9"][..], "at most 8"),
        (&["--png-scale", "two"][..], "is not a number"),
    ] {
        let run = figures_png(&result, &out, extra);
        assert_eq!(run.status.code(), Some(2), "{extra:?}: {}", stderr(&run));
        assert!(
            stderr(&run).contains("--png-scale") && stderr(&run).contains(says),
            "{extra:?}: {}",
            stderr(&run)
        );
    }
    // --png-scale alone: it scales nothing.
    let run = coordinator(&[
        "figures".as_ref(),
        result.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--png-scale".as_ref(),
        "3".as_ref(),
    ]);
    assert_eq!(run.status.code(), Some(2), "{}", stderr(&run));
    assert!(stderr(&run).contains("--png"), "{}", stderr(&run));
    assert!(!out.exists(), "nothing written for a bad command line");

    // --out names a file: the directory cannot be made.
    let file = dir.path().join("a-file");
    std::fs::write(&file, "not a directory").unwrap();
    let run = figures_png(&result, &file, &[]);
    assert_eq!(run.status.code(), Some(1), "{}", stderr(&run));
    assert!(
        stderr(&run).contains(&format!("creating {}", file.display())),
        "{}",
        stderr(&run)
    );

    // A PNG's place is taken by a directory (root writes anywhere, so a mode would not
    // stop this test's writes): that file is named and the command stops.
    let taken = out.join("fig1a-bit-displacement.png");
    std::fs::create_dir_all(&taken).unwrap();
    let run = figures_png(&result, &out, &[]);
    assert_eq!(run.status.code(), Some(1), "{}", stderr(&run));
    assert!(
        stderr(&run).contains(&format!("writing {}", taken.display())),
        "{}",
        stderr(&run)
    );
    // The control: with the place free, the same command succeeds.
    std::fs::remove_dir(&taken).unwrap();
    let run = figures_png(&result, &out, &[]);
    assert!(run.status.success(), "{}", stderr(&run));
    assert!(taken.is_file());
}

#[test]
fn a_job_s_pngs_are_the_offline_ones() {
    let b = bins();
    let dir = TempDir::new("png-job");
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &[],
    );
    let _worker = Worker::start(&b.worker, &c.url, 2, dir.path(), "w0", &[]);
    let http = c.client();
    let id = http.submit(SPEC);
    follow(&http, &id);
    let result = http.get(&format!("/v1/jobs/{id}/result"));
    assert_eq!(result.status, 200, "{}", result.text());
    let result_json = dir.path().join("result.json");
    std::fs::write(&result_json, &result.body).unwrap();

    let fetched = dir.path().join("fetched");
    let run = coordinator(&[
        "figures".as_ref(),
        id.as_ref(),
        "--url".as_ref(),
        c.url.as_ref(),
        "--out".as_ref(),
        fetched.as_os_str(),
        "--png".as_ref(),
        "--png-scale".as_ref(),
        "1".as_ref(),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let offline = dir.path().join("offline");
    let run = figures_png(&result_json, &offline, &["--png-scale", "1"]);
    assert!(run.status.success(), "{}", stderr(&run));

    let names = stems(&offline, "png");
    assert_eq!(names.len(), 12, "{names:?}");
    assert!(names.contains("fig6-calibration"), "{names:?}");
    assert_eq!(stems(&fetched, "png"), names);
    assert_eq!(stems(&fetched, "svg"), names);
    for name in &names {
        let file = format!("{name}.png");
        let png = std::fs::read(fetched.join(&file)).unwrap();
        assert!(
            png == std::fs::read(offline.join(&file)).unwrap(),
            "{file}: the job's PNG differs from the offline one"
        );
        let svg = std::fs::read_to_string(fetched.join(format!("{name}.svg"))).unwrap();
        let (w, h) = svg_size(&svg);
        assert_eq!(
            decoded_size(&png),
            (w as u32, h as u32),
            "{name} at scale 1"
        );
    }
}
