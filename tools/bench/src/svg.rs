//! A latency-distribution picture as a self-contained SVG: one cumulative
//! distribution curve per configuration on a logarithmic time axis, so
//! medians, tails and stalls of runtimes 20x apart fit on one chart.

use std::fmt::Write;
use std::time::Duration;

const W: f64 = 1040.0;
const H: f64 = 480.0;
const LEFT: f64 = 60.0;
const RIGHT: f64 = 350.0;
const TOP: f64 = 30.0;
const BOTTOM: f64 = 50.0;
const COLORS: [&str; 12] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf", "#393b79", "#637939",
];

/// Draws the CDFs of `series` (label, samples sorted ascending).
pub fn latency_cdf(title: &str, series: &[(String, &[Duration])]) -> String {
    let us = |d: &Duration| d.as_secs_f64() * 1e6;
    let all = series.iter().flat_map(|(_, s)| s.iter().map(us));
    let (lo, hi) = all.fold((f64::MAX, 0f64), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = (
        10f64.powf(lo.max(1e-3).log10().floor()),
        10f64.powf(hi.max(1e-3).log10().ceil()),
    );
    let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
    let x = |v: f64| LEFT + pw * (v.max(lo).log10() - lo.log10()) / (hi.log10() - lo.log10());
    let y = |q: f64| TOP + ph * (1.0 - q);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" font-size="12">
<rect width="{W}" height="{H}" fill="white"/>
<text x="{}" y="18" text-anchor="middle" font-size="14">{}</text>
"#,
        LEFT + pw / 2.0,
        escape(title)
    );
    // Grid: decades and their 2x, 5x on x; tenths on y.
    let mut d = lo;
    while d <= hi * 1.001 {
        for m in [1.0, 2.0, 5.0] {
            let v = d * m;
            if v > hi * 1.001 {
                break;
            }
            let _ = writeln!(
                s,
                r##"<line x1="{0:.1}" y1="{TOP}" x2="{0:.1}" y2="{1:.1}" stroke="#ddd"/><text x="{0:.1}" y="{2:.1}" text-anchor="middle">{3}</text>"##,
                x(v),
                TOP + ph,
                TOP + ph + 16.0,
                v
            );
        }
        d *= 10.0;
    }
    for k in 0..=10 {
        let q = k as f64 / 10.0;
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{0:.1}" x2="{1:.1}" y2="{0:.1}" stroke="#ddd"/><text x="{2:.1}" y="{3:.1}" text-anchor="end">{q:.1}</text>"##,
            y(q),
            LEFT + pw,
            LEFT - 6.0,
            y(q) + 4.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">tick latency (us, log scale)</text><text x="14" y="{:.1}" transform="rotate(-90 14 {:.1})" text-anchor="middle">fraction of ticks</text>"#,
        LEFT + pw / 2.0,
        H - 10.0,
        TOP + ph / 2.0,
        TOP + ph / 2.0
    );
    for (i, (label, samples)) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let n = samples.len();
        // At most ~400 points per curve, always keeping the maximum.
        let step = n.div_ceil(400).max(1);
        let mut pts = String::new();
        for k in (0..n).step_by(step).chain(std::iter::once(n - 1)) {
            let _ = write!(
                pts,
                "{:.1},{:.1} ",
                x(us(&samples[k])),
                y((k + 1) as f64 / n as f64)
            );
        }
        let ly = TOP + 10.0 + 18.0 * i as f64;
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{color}" stroke-width="1.5" points="{pts}"/>
<line x1="{0:.1}" y1="{ly:.1}" x2="{1:.1}" y2="{ly:.1}" stroke="{color}" stroke-width="3"/><text x="{2:.1}" y="{3:.1}">{4}</text>"#,
            W - RIGHT + 10.0,
            W - RIGHT + 30.0,
            W - RIGHT + 36.0,
            ly + 4.0,
            escape(label)
        );
    }
    s.push_str("</svg>\n");
    s
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}
