//! Dependency-free SVG line charts with error bands, laid out as a grid of panels.
//!
//! Hand-written rather than pulled from a plotting crate: text in SVG needs no font files,
//! so the charts render the same on every machine (plotting crates need system fonts or a
//! shipped font to measure text).

use std::fmt::Write;

/// One line.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Points `(x, y)`.
    pub points: Vec<(f64, f64)>,
    /// Half-width of a shaded band around each point (e.g. the standard error).
    pub band: Option<Vec<f64>>,
}

/// One panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    /// Panel title.
    pub title: String,
    /// X-axis label.
    pub x_label: String,
    /// Y-axis label.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
}

/// Ten colours (matplotlib's "tab10"); series beyond them repeat the colours dashed.
const PALETTE: [&str; 10] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
    "#bcbd22", "#7f7f7f",
];
/// The line patterns of successive rounds through the palette.
const DASHES: [&str; 3] = ["", "7,4", "2,3"];

/// The colour and dash pattern of the `k`-th series label of a figure.
fn style(k: usize) -> (&'static str, &'static str) {
    (
        PALETTE[k % PALETTE.len()],
        DASHES[(k / PALETTE.len()) % DASHES.len()],
    )
}

/// `stroke-dasharray` for a pattern ("" for a solid line).
fn dash_attr(dash: &str) -> String {
    if dash.is_empty() {
        String::new()
    } else {
        format!(r#" stroke-dasharray="{dash}""#)
    }
}

const W: f64 = 440.0;
const H: f64 = 320.0;
const LEFT: f64 = 64.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 36.0;
const BOTTOM: f64 = 48.0;
const LEGEND_W: f64 = 196.0;

/// Round tick positions covering `[lo, hi]`.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let start = (lo / step).ceil() as i64;
    let end = (hi / step).floor() as i64;
    (start..=end).map(|k| k as f64 * step).collect()
}

fn fmt_tick(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.1e}")
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn bounds(chart: &Chart) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in &chart.series {
        for (i, &(x, y)) in s.points.iter().enumerate() {
            let b = s
                .band
                .as_ref()
                .and_then(|b| b.get(i))
                .copied()
                .unwrap_or(0.0);
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y - b);
            y1 = y1.max(y + b);
        }
    }
    if x0 > x1 {
        return (0.0, 1.0, 0.0, 1.0);
    }
    if y0 >= 0.0 && y0 < 0.2 * y1 {
        y0 = 0.0;
    }
    if (y1 - y0).abs() < 1e-12 {
        y1 = y0 + 1.0;
    }
    if (x1 - x0).abs() < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = 0.04 * (y1 - y0);
    (x0, x1, if y0 == 0.0 { 0.0 } else { y0 - pad }, y1 + pad)
}

/// One chart at `(ox, oy)`; a series' style is that of its label's index in `labels`.
fn panel(out: &mut String, chart: &Chart, labels: &[&str], ox: f64, oy: f64) {
    let (x0, x1, y0, y1) = bounds(chart);
    let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
    let px = |x: f64| ox + LEFT + (x - x0) / (x1 - x0) * pw;
    let py = |y: f64| oy + TOP + (1.0 - (y - y0) / (y1 - y0)) * ph;
    let _ = writeln!(
        out,
        r##"<rect x="{:.1}" y="{:.1}" width="{pw:.1}" height="{ph:.1}" fill="#fff" stroke="#444"/>"##,
        ox + LEFT,
        oy + TOP
    );
    for t in nice_ticks(x0, x1, 6) {
        let x = px(t);
        let _ = writeln!(
            out,
            r##"<line x1="{x:.1}" y1="{:.1}" x2="{x:.1}" y2="{:.1}" stroke="#ddd"/><text x="{x:.1}" y="{:.1}" text-anchor="middle" font-size="11">{}</text>"##,
            oy + TOP,
            oy + TOP + ph,
            oy + TOP + ph + 14.0,
            fmt_tick(t)
        );
    }
    for t in nice_ticks(y0, y1, 6) {
        let y = py(t);
        let _ = writeln!(
            out,
            r##"<line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end" font-size="11">{}</text>"##,
            ox + LEFT,
            ox + LEFT + pw,
            ox + LEFT - 5.0,
            y + 4.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="13" font-weight="bold">{}</text>"##,
        ox + W / 2.0,
        oy + 20.0,
        escape(&chart.title)
    );
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="12">{}</text>"##,
        ox + LEFT + pw / 2.0,
        oy + H - 12.0,
        escape(&chart.x_label)
    );
    let _ = writeln!(
        out,
        r##"<text transform="translate({:.1},{:.1}) rotate(-90)" text-anchor="middle" font-size="12">{}</text>"##,
        ox + 16.0,
        oy + TOP + ph / 2.0,
        escape(&chart.y_label)
    );
    for s in &chart.series {
        let k = labels.iter().position(|l| *l == s.label).unwrap_or(0);
        let (color, dash) = style(k);
        if let Some(band) = &s.band {
            let upper = s
                .points
                .iter()
                .zip(band)
                .map(|(&(x, y), b)| (px(x), py(y + b)));
            let lower: Vec<_> = s
                .points
                .iter()
                .zip(band)
                .map(|(&(x, y), b)| (px(x), py(y - b)))
                .collect();
            let pts: Vec<String> = upper
                .chain(lower.into_iter().rev())
                .map(|(x, y)| format!("{x:.1},{y:.1}"))
                .collect();
            let _ = writeln!(
                out,
                r#"<polygon points="{}" fill="{color}" fill-opacity="0.18" stroke="none"/>"#,
                pts.join(" ")
            );
        }
        let pts: Vec<String> = s
            .points
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y)))
            .collect();
        let _ = writeln!(
            out,
            r#"<polyline points="{}" fill="none" stroke="{color}" stroke-width="2"{}/>"#,
            pts.join(" "),
            dash_attr(dash)
        );
        // A line of one point draws nothing: a method measured at one budget or length so
        // far is a dot.
        if let [(x, y)] = s.points[..] {
            let _ = writeln!(
                out,
                r#"<circle cx="{:.1}" cy="{:.1}" r="4" fill="{color}"/>"#,
                px(x),
                py(y)
            );
        }
    }
}

/// A figure: a title above a grid of panels, at most `columns` per row, and one legend
/// beside the grid (a label has the same colour and pattern in every panel).
pub fn render_svg(title: &str, charts: &[Chart], columns: usize) -> String {
    let mut labels: Vec<&str> = Vec::new();
    for s in charts.iter().flat_map(|c| &c.series) {
        if !labels.contains(&s.label.as_str()) {
            labels.push(&s.label);
        }
    }
    let cols = columns.clamp(1, charts.len().max(1));
    let rows = charts.len().div_ceil(cols).max(1);
    let legend_h = 16.0 * labels.len() as f64 + 8.0;
    let width = W * cols as f64
        + if labels.is_empty() {
            0.0
        } else {
            LEGEND_W + 16.0
        };
    let height = 30.0 + (H * rows as f64).max(TOP + legend_h + 8.0);
    let mut out = String::new();
    let _ = writeln!(
        out,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0}" height="{height:.0}" viewBox="0 0 {width:.0} {height:.0}" font-family="DejaVu Sans, Helvetica, Arial, sans-serif">"##
    );
    let _ = writeln!(out, r##"<rect width="100%" height="100%" fill="#fff"/>"##);
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="20" text-anchor="middle" font-size="15" font-weight="bold">{}</text>"##,
        width / 2.0,
        escape(title)
    );
    for (i, c) in charts.iter().enumerate() {
        panel(
            &mut out,
            c,
            &labels,
            W * (i % cols) as f64,
            30.0 + H * (i / cols) as f64,
        );
    }
    if !labels.is_empty() {
        let (lx, ly) = (W * cols as f64 + 4.0, 30.0 + TOP);
        let _ = writeln!(
            out,
            r##"<rect x="{lx:.1}" y="{ly:.1}" width="{LEGEND_W:.1}" height="{legend_h:.1}" fill="#fff" stroke="#bbb"/>"##
        );
        for (k, label) in labels.iter().enumerate() {
            let (color, dash) = style(k);
            let y = ly + 16.0 + 16.0 * k as f64;
            let _ = writeln!(
                out,
                r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{color}" stroke-width="3"{}/><text x="{:.1}" y="{y:.1}" font-size="11">{}</text>"#,
                lx + 6.0,
                y - 4.0,
                lx + 28.0,
                y - 4.0,
                dash_attr(dash),
                lx + 34.0,
                escape(label)
            );
        }
    }
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(
            nice_ticks(0.0, 100.0, 5),
            vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
        );
        let t = nice_ticks(0.13, 0.87, 4);
        assert!(t.first().unwrap() >= &0.13 && t.last().unwrap() <= &0.87 && t.len() >= 3);
    }

    #[test]
    fn svg_has_one_polyline_per_series_and_escapes_text() {
        let chart = Chart {
            title: "a < b".into(),
            x_label: "queries".into(),
            y_label: "sub-optimality".into(),
            series: vec![
                Series {
                    label: "one".into(),
                    points: vec![(0.0, 1.0), (1.0, 0.5)],
                    band: Some(vec![0.1, 0.1]),
                },
                Series {
                    label: "two".into(),
                    points: vec![(0.0, 2.0), (1.0, 0.2)],
                    band: None,
                },
            ],
        };
        let svg = render_svg("T", &[chart.clone(), chart.clone()], 2);
        assert_eq!(svg.matches("<polyline").count(), 4);
        assert_eq!(svg.matches("<circle").count(), 0);
        // One legend for the figure: an entry per label, not per panel.
        assert_eq!(svg.matches(">one</text>").count(), 1);
        assert_eq!(svg.matches("<polygon").count(), 2);
        assert!(svg.contains("a &lt; b") && svg.ends_with("</svg>\n"));
        // A series of one point is drawn as a dot.
        let mut single = chart;
        single.series[0].points.truncate(1);
        single.series[0].band = None;
        let svg = render_svg("T", &[single], 2);
        assert_eq!(svg.matches("<circle").count(), 1);
    }

    #[test]
    fn labels_keep_their_style_across_panels_and_beyond_the_palette_lines_are_dashed() {
        let series = |label: &str| Series {
            label: label.into(),
            points: vec![(0.0, 0.0), (1.0, 1.0)],
            band: None,
        };
        let chart = |labels: &[&str]| Chart {
            title: "p".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: labels.iter().map(|l| series(l)).collect(),
        };
        // "b" is the second label of the figure, though first in the second panel.
        let svg = render_svg("T", &[chart(&["a", "b"]), chart(&["b"])], 2);
        let b = format!(r#"stroke="{}" stroke-width="2""#, PALETTE[1]);
        assert_eq!(svg.matches(&b).count(), 2, "{svg}");
        let many: Vec<String> = (0..12).map(|i| format!("m{i}")).collect();
        let refs: Vec<&str> = many.iter().map(String::as_str).collect();
        let svg = render_svg("T", &[chart(&refs)], 1);
        assert_eq!(
            svg.matches(r#"stroke-dasharray="7,4""#).count(),
            4,
            "2 lines + 2 legend keys"
        );
        assert_ne!(style(0), style(10));
    }
}
