//! A latency-distribution plot as a standalone SVG document: latency against
//! percentile on HdrHistogram's log axis (50, 90, 99, 99.9 … equally spaced), one line
//! per series. Written by hand because the plot is a few dozen lines of markup and the
//! plotting crates pull fonts and system libraries.

const W: f64 = 900.0;
const H: f64 = 520.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 250.0;
const TOP: f64 = 50.0;
const BOTTOM: f64 = 60.0;
const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// log10(1 / (1 − q)): 0 at p0, 1 at p90, 2 at p99, 3 at p99.9.
fn tail(percentile: f64) -> f64 {
    let q = (percentile / 100.0).clamp(0.0, 0.99999);
    -(1.0 - q).log10()
}

/// `series`: (label, points of (percentile 0..=100, latency ms)) as
/// [`crate::LatencyProfile::curve`] gives them. Empty series are listed as "no data".
pub fn percentile_plot(title: &str, series: &[(String, Vec<(f64, f64)>)]) -> String {
    let x_max = 5.0; // p99.999
    let y_max = series
        .iter()
        .flat_map(|(_, pts)| pts.iter().map(|p| p.1))
        .fold(0.0f64, f64::max)
        .max(1e-3);
    // A round top for the y axis: 1, 2 or 5 × 10^k above the maximum.
    let mag = 10f64.powf(y_max.log10().floor());
    let top = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|v| *v >= y_max)
        .unwrap_or(10.0 * mag);
    let pw = W - LEFT - RIGHT;
    let ph = H - TOP - BOTTOM;
    let px = |p: f64| LEFT + pw * tail(p).min(x_max) / x_max;
    let py = |ms: f64| TOP + ph * (1.0 - (ms / top).clamp(0.0, 1.0));
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" \
         viewBox=\"0 0 {W} {H}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{}\" y=\"28\" font-size=\"16\" text-anchor=\"middle\">{}</text>\n",
        LEFT + pw / 2.0,
        escape(title)
    );
    // Grid and axis labels.
    for (i, label) in ["0", "90", "99", "99.9", "99.99", "99.999"]
        .iter()
        .enumerate()
    {
        let x = LEFT + pw * i as f64 / x_max;
        s += &format!(
            "<line x1=\"{x:.1}\" y1=\"{TOP}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#ddd\"/>\n\
             <text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{label}</text>\n",
            TOP + ph,
            TOP + ph + 18.0
        );
    }
    for i in 0..=5 {
        let v = top * i as f64 / 5.0;
        let y = py(v);
        s += &format!(
            "<line x1=\"{LEFT}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>\n\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>\n",
            LEFT + pw,
            LEFT - 6.0,
            y + 4.0,
            trim(v)
        );
    }
    s += &format!(
        "<rect x=\"{LEFT}\" y=\"{TOP}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" stroke=\"#444\"/>\n\
         <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">percentile</text>\n\
         <text transform=\"translate(22 {:.1}) rotate(-90)\" text-anchor=\"middle\">latency (ms)</text>\n",
        LEFT + pw / 2.0,
        H - 14.0,
        TOP + ph / 2.0
    );
    for (i, (label, pts)) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let ly = TOP + 10.0 + 20.0 * i as f64;
        let lx = W - RIGHT + 16.0;
        let text = if pts.is_empty() {
            format!("{label} (no data)")
        } else {
            label.clone()
        };
        s += &format!(
            "<line x1=\"{lx}\" y1=\"{ly}\" x2=\"{}\" y2=\"{ly}\" stroke=\"{colour}\" stroke-width=\"2\"/>\n\
             <text x=\"{}\" y=\"{}\">{}</text>\n",
            lx + 22.0,
            lx + 28.0,
            ly + 4.0,
            escape(&text)
        );
        if pts.is_empty() {
            continue;
        }
        let path: Vec<String> = pts
            .iter()
            .map(|(p, ms)| format!("{:.1},{:.1}", px(*p), py(*ms)))
            .collect();
        s += &format!(
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\" points=\"{}\"/>\n",
            path.join(" ")
        );
    }
    s += "</svg>\n";
    s
}

fn trim(v: f64) -> String {
    let t = format!("{v:.3}");
    t.trim_end_matches('0').trim_end_matches('.').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plot_is_one_svg_with_a_line_per_series() {
        let a = vec![(0.0, 0.5), (50.0, 1.0), (99.0, 2.5), (100.0, 3.0)];
        let svg = percentile_plot(
            "capture <-> command",
            &[("e2e".into(), a), ("empty".into(), vec![])],
        );
        assert!(svg.starts_with("<svg"));
        assert!(svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert!(svg.contains("empty (no data)"));
        assert!(
            svg.contains("capture &lt;-&gt; command"),
            "titles are escaped"
        );
        // y axis tops out at a round 5 ms above the 3 ms maximum.
        assert!(svg.contains(">5</text>"));
    }

    #[test]
    fn the_percentile_axis_is_logarithmic_in_the_tail() {
        assert!((tail(90.0) - 1.0).abs() < 1e-9);
        assert!((tail(99.0) - 2.0).abs() < 1e-9);
        assert_eq!(tail(0.0), 0.0);
    }
}
