//! The figures as PNG, for a report that takes no SVG: `coordinator figures --png`
//! (docs/api.md, "Figures as PNG") rasterizes each figure's SVG with resvg.
//!
//! The SVG leaves its text to the viewer (`font-family="sans-serif"`), so a PNG made
//! with the fonts of the machine would differ from machine to machine, or miss its text
//! where no font is installed. Here every `<text>` is drawn with one font compiled into
//! the binary, DejaVu Sans 2.37 (`coordinator/assets/fonts/`, with its license), and no
//! other font is ever looked up: the same SVG gives the same PNG bytes wherever this
//! binary runs. Nothing outside the SVG is read either: an `<image>` (ours have none; a
//! coordinator's SVG could) is left out rather than loaded from a file or a data URL.

use std::path::Path;

use anyhow::{Context, Result, bail};
use resvg::{tiny_skia, usvg};

/// DejaVu Sans 2.37, "Book": the one font of every PNG (its license:
/// `coordinator/assets/fonts/LICENSE`).
pub const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// The name of [`FONT`], for messages and docs.
pub const FONT_NAME: &str = "DejaVu Sans 2.37";

/// The default of `--png-scale`: pixels per SVG unit. A chart (760 × 440) becomes
/// 1520 × 880 px, the calibration (760 × 600) 1520 × 1200 px: sharp at a report's
/// column width.
pub const DEFAULT_SCALE: f32 = 2.0;

/// The largest `--png-scale`: a chart of 6080 × 3520 px (86 MB of pixels in memory).
pub const MAX_SCALE: f32 = 8.0;

/// The largest side of a PNG, in pixels: an SVG that declares a larger canvas (a
/// coordinator's could) is refused rather than allocated.
const MAX_SIDE: u32 = 16_384;

/// Parse `--png-scale`: a number in (0, [`MAX_SCALE`]].
pub fn parse_scale(text: &str) -> Result<f32, String> {
    let scale: f32 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number"))?;
    if !(scale.is_finite() && scale > 0.0 && scale <= MAX_SCALE) {
        return Err(format!(
            "{text} is out of range: the scale is pixels per SVG unit, more than 0 and at most {MAX_SCALE}"
        ));
    }
    Ok(scale)
}

/// The only font there is: every family the SVG names (ours name `sans-serif`) is
/// [`FONT`], and a character it lacks has no fallback (DejaVu Sans has every one our
/// figures write: Greek, sub- and superscripts, combining accents, math signs).
struct OneFont;

impl usvg::FontResolver for OneFont {
    fn select_font(&self, _: &usvg::Font) -> Option<usvg::FontKey> {
        Some(usvg::FontKey(0))
    }

    fn select_fallback(
        &self,
        _: char,
        _: &usvg::Font,
        _: &[usvg::FontKey],
    ) -> Option<usvg::FontKey> {
        None
    }

    fn load(&self, key: usvg::FontKey) -> Option<usvg::FontData> {
        (key == usvg::FontKey(0)).then(|| usvg::FontData::new(FONT, 0))
    }
}

/// Rasterize an SVG document at `scale` pixels per SVG unit: a PNG of
/// round(width × scale) × round(height × scale) pixels, 8-bit RGBA, its text drawn
/// with [`FONT`].
pub fn render(svg: &str, scale: f32) -> Result<Vec<u8>> {
    if !(scale.is_finite() && scale > 0.0 && scale <= MAX_SCALE) {
        bail!("the PNG scale {scale} is not in (0, {MAX_SCALE}]");
    }
    let options = usvg::Options {
        font_family: "sans-serif".to_string(),
        ..Default::default()
    };
    let resolvers = usvg::Resolvers {
        image_href: usvg::ImageHrefResolver {
            resolve_data: Box::new(|_, _, _, _| None),
            resolve_string: Box::new(|_, _, _| None),
        },
        font: &OneFont,
    };
    let tree = usvg::Tree::from_str(svg, &options, &resolvers).context("reading the SVG")?;
    let size = tree.size();
    let side = |units: f32| {
        let pixels = (units * scale).round();
        (pixels >= 1.0 && pixels <= MAX_SIDE as f32).then_some(pixels as u32)
    };
    let (Some(width), Some(height)) = (side(size.width()), side(size.height())) else {
        bail!(
            "an SVG of {} × {} at scale {scale} is not between 1 and {MAX_SIDE} pixels a side",
            size.width(),
            size.height()
        );
    };
    let mut pixmap = tiny_skia::Pixmap::new(width, height)
        .with_context(|| format!("no {width} × {height} canvas"))?;
    resvg::render(
        &tree,
        tiny_skia::Transform::from_scale(scale, scale),
        &mut pixmap.as_mut(),
    );
    pixmap.encode_png().context("encoding the PNG")
}

/// Rasterize `svg` ([`render`]) into the file `path`, naming it in any error.
pub fn write(svg: &str, scale: f32, path: &Path) -> Result<()> {
    let png = render(svg, scale).with_context(|| format!("drawing {}", path.display()))?;
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))
}

/// The line that says where the PNG files of `--png` went, at what scale and in what font.
pub fn say_written(count: usize, scale: f32, out: &Path) {
    println!(
        "figures: {count} PNG files in {} ({scale} px per SVG unit, text in {FONT_NAME})",
        out.display()
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::{Chart, Series, render as chart_svg, render_calibration};
    use shared::stats::calibration::CalibrationRow;

    /// Width, height and RGBA pixels of a PNG, read by the `png` crate.
    fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .expect("a PNG");
        let mut pixels = vec![0; reader.output_buffer_size().expect("a size")];
        let info = reader.next_frame(&mut pixels).expect("its frame");
        assert_eq!(
            (info.color_type, info.bit_depth),
            (png::ColorType::Rgba, png::BitDepth::Eight)
        );
        pixels.truncate(info.buffer_size());
        (info.width, info.height, pixels)
    }

    fn pixel(image: &(u32, u32, Vec<u8>), x: u32, y: u32) -> [u8; 4] {
        let at = 4 * (y * image.0 + x) as usize;
        image.2[at..at + 4].try_into().unwrap()
    }

    /// A chart with a title, axis labels, a legend and one line.
    fn chart() -> String {
        chart_svg(&Chart::new(
            "L(δ) near δ_opt: G₁₂, ω̂_bit",
            "δ",
            "log-likelihood",
            vec![Series::new("series α", &[0.0, 1.0, 2.0], &[1.0, 3.0, 2.0])],
        ))
    }

    /// The same SVG with every `<text …>…</text>` cut out.
    fn without_text(svg: &str) -> String {
        let mut out = String::new();
        let mut rest = svg;
        while let Some(open) = rest.find("<text") {
            out.push_str(&rest[..open]);
            let close = rest[open..].find("</text>").expect("closed") + open;
            rest = &rest[close + "</text>".len()..];
        }
        out.push_str(rest);
        out
    }

    #[test]
    fn the_size_is_the_svg_s_times_the_scale() {
        for (scale, size) in [(1.0, (760, 440)), (2.0, (1520, 880)), (0.5, (380, 220))] {
            let image = decode(&render(&chart(), scale).unwrap());
            assert_eq!((image.0, image.1), size, "scale {scale}");
        }
        let rows: Vec<CalibrationRow> = [0.04, 0.06]
            .iter()
            .map(|&delta| CalibrationRow {
                delta,
                n: 10,
                counts: vec![5, 5],
                mean: 0.05,
                sd: 0.01,
                edge_fraction: 1.0,
                acceptance: vec![0.04, 0.06],
                germs: 10,
                delta_hat: None,
            })
            .collect();
        let calibration = render_calibration(&rows, None, 0.06);
        let image = decode(&render(&calibration, 2.0).unwrap());
        assert_eq!((image.0, image.1), (1520, 1200));
    }

    #[test]
    fn the_same_svg_gives_the_same_bytes() {
        let svg = chart();
        let first = render(&svg, 2.0).unwrap();
        assert_eq!(first, render(&svg, 2.0).unwrap());
        // The control: another SVG gives other bytes.
        assert_ne!(
            first,
            render(&svg.replace("series α", "series β"), 2.0).unwrap()
        );
    }

    #[test]
    fn the_text_is_drawn() {
        let svg = chart();
        let stripped = without_text(&svg);
        assert!(svg.contains("<text") && !stripped.contains("<text"));
        let with = decode(&render(&svg, 1.0).unwrap());
        let bare = decode(&render(&stripped, 1.0).unwrap());
        // The title's band (y 10…30 px, "L(δ) near …" centred at 380): ink with the
        // text, white without.
        let dark = |image: &(u32, u32, Vec<u8>)| {
            (10..30)
                .flat_map(|y| (200..560).map(move |x| (x, y)))
                .filter(|&(x, y)| pixel(image, x, y)[0] < 128)
                .count()
        };
        assert!(
            dark(&with) > 200,
            "{} dark pixels in the title",
            dark(&with)
        );
        assert_eq!(dark(&bare), 0);
        // A font that draws nothing would pass the first check on nothing: a resolver
        // with no font gives the stripped image, bit for bit.
        let no_font = usvg::Tree::from_str(&svg, &usvg::Options::default(), &Default::default())
            .expect("parses");
        let mut pixmap = tiny_skia::Pixmap::new(760, 440).unwrap();
        resvg::render(
            &no_font,
            tiny_skia::Transform::default(),
            &mut pixmap.as_mut(),
        );
        assert_eq!(decode(&pixmap.encode_png().unwrap()).2, bare.2);
        assert_ne!(with.2, bare.2);
    }

    #[test]
    fn the_pixels_are_the_svg_s_colours() {
        let svg = r##"<svg xmlns="http://www.w3.org/2000/svg" width="100" height="50" viewBox="0 0 100 50"><rect width="100" height="50" fill="white"/><rect x="10" y="10" width="20" height="10" fill="#1f77b4"/><circle cx="70" cy="25" r="5" fill="#d62728"/></svg>"##;
        let image = decode(&render(svg, 2.0).unwrap());
        assert_eq!((image.0, image.1), (200, 100));
        assert_eq!(pixel(&image, 1, 1), [255, 255, 255, 255], "the background");
        // (20, 15) in SVG units is (40, 30) in pixels at scale 2.
        assert_eq!(pixel(&image, 40, 30), [0x1f, 0x77, 0xb4, 255], "the rect");
        assert_eq!(
            pixel(&image, 140, 50),
            [0xd6, 0x27, 0x28, 255],
            "the circle"
        );
        // Outside the circle (r = 5 units = 10 px) and the rect: the background.
        assert_eq!(pixel(&image, 140, 62), [255, 255, 255, 255]);
        assert_eq!(pixel(&image, 62, 30), [255, 255, 255, 255]);
    }

    #[test]
    fn a_plotted_point_is_where_the_chart_puts_it() {
        let c = Chart {
            markers: true,
            ..Chart::new(
                "p",
                "x",
                "y",
                vec![Series::new("", &[0.0, 1.0], &[0.0, 1.0])],
            )
        };
        let svg = chart_svg(&c);
        // Where the SVG puts the first marker, and in what colour.
        let circle = &svg[svg.find("<circle").expect("a marker")..];
        let attr = |name: &str| {
            let from = circle.find(&format!(" {name}=\"")).expect(name) + name.len() + 3;
            circle[from..from + circle[from..].find('"').unwrap()].to_string()
        };
        let (cx, cy): (f32, f32) = (attr("cx").parse().unwrap(), attr("cy").parse().unwrap());
        let fill = attr("fill");
        let rgb = u32::from_str_radix(fill.trim_start_matches('#'), 16).expect(&fill);
        let image = decode(&render(&svg, 2.0).unwrap());
        let at = pixel(&image, (cx * 2.0) as u32, (cy * 2.0) as u32);
        assert_eq!(
            at,
            [(rgb >> 16) as u8, (rgb >> 8) as u8, rgb as u8, 255],
            "the marker at ({cx}, {cy}) is {fill}"
        );
        // The control: the plot's background a few units off is white.
        assert_eq!(
            pixel(&image, (cx * 2.0) as u32 + 40, (cy * 2.0) as u32 - 40),
            [255, 255, 255, 255]
        );
    }

    #[test]
    fn bad_scales_and_svgs_are_refused() {
        assert_eq!(parse_scale("2"), Ok(2.0));
        assert_eq!(parse_scale(" 0.5 "), Ok(0.5));
        for bad in ["0", "-1", "8.5", "nan", "inf", "two", ""] {
            assert!(parse_scale(bad).is_err(), "{bad}");
        }
        assert!(render(&chart(), 0.0).is_err());
        let e = render("<svg", 1.0).unwrap_err();
        assert!(format!("{e:#}").contains("reading the SVG"), "{e:#}");
        let huge = r#"<svg xmlns="http://www.w3.org/2000/svg" width="100000" height="10"/>"#;
        let e = render(huge, 1.0).unwrap_err().to_string();
        assert!(e.contains("16384 pixels a side"), "{e}");
    }
}
