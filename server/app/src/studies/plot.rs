//! Line plots as SVG, through plotters' SVG backend.
//!
//! Built with plotters' default features off (`svg_backend`, `line_series`): no font library and
//! no system fonts. Text still renders, because the SVG backend writes `<text>` elements and
//! leaves the glyphs to the viewer; without a font library plotters only *estimates* text extents
//! for layout (its `naive` font module), which is good enough for axis labels and a legend.

use anyhow::anyhow;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Drawn dashed (e.g. a second family of curves in the same colours).
    pub dashed: bool,
}

#[derive(Debug, Clone)]
pub struct Plot {
    /// File stem of the SVG (`<name>.svg`).
    pub name: String,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    pub series: Vec<Series>,
}

const SIZE: (u32, u32) = (1100, 600);
/// Room right of the plot for the legend, pixels.
const LEGEND_WIDTH: u32 = 300;

/// Colour-blind-safe qualitative palette (Okabe and Ito 2008), its pale yellow swapped for grey,
/// which shows on white.
const COLOURS: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
    RGBColor(128, 128, 128),
];

/// The SVG document of a plot.
///
/// Log axes are drawn as linear axes over log10 of the values, with our own ticks at 1, 2, 3 and
/// 5 × 10^k: plotters' own log axis labels only powers of ten and their multiples above the first
/// one in range, which leaves a 2–20 m axis with two labels.
pub fn render_svg(plot: &Plot) -> anyhow::Result<String> {
    let to_u = |x: f64| if plot.log_x { x.log10() } else { x };
    let to_v = |y: f64| if plot.log_y { y.log10() } else { y };
    let usable = |(x, y): (f64, f64)| {
        x.is_finite() && y.is_finite() && (!plot.log_x || x > 0.0) && (!plot.log_y || y > 0.0)
    };
    let series: Vec<Vec<(f64, f64)>> = plot
        .series
        .iter()
        .map(|s| {
            s.points
                .iter()
                .copied()
                .filter(|p| usable(*p))
                .map(|(x, y)| (to_u(x), to_v(y)))
                .collect()
        })
        .collect();
    let all = || series.iter().flatten();
    if all().next().is_none() {
        return Err(anyhow!("nothing to plot"));
    }
    let (u0, u1) = bounds(all().map(|p| p.0));
    let (v0, v1) = bounds(all().map(|p| p.1));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&plot.title, ("sans-serif", 22))
            .margin(16)
            // The legend goes right of the plot, where it can hide no curve.
            .margin_right(LEGEND_WIDTH)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(u0..u1, v0..v1)
            .map_err(|e| anyhow!("{e}"))?;
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(plot.x_label.as_str())
            .y_desc(plot.y_label.as_str())
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .label_style(("sans-serif", 14));
        // Log axes get their ticks below; plotters draws only the linear ones.
        if plot.log_x {
            mesh.disable_x_mesh().x_labels(0);
        }
        if plot.log_y {
            mesh.disable_y_mesh().y_labels(0);
        }
        mesh.draw().map_err(|e| anyhow!("{e}"))?;

        let grid = BLACK.mix(0.15);
        let label = |anchor: (HPos, VPos)| {
            TextStyle::from(("sans-serif", 14).into_font()).pos(Pos::new(anchor.0, anchor.1))
        };
        if plot.log_x {
            for (u, text) in log_ticks(u0, u1) {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(u, v0), (u, v1)],
                        grid,
                    )))
                    .map_err(|e| anyhow!("{e}"))?;
                let (px, py) = chart.backend_coord(&(u, v0));
                root.draw(&Text::new(
                    text,
                    (px, py + 8),
                    label((HPos::Center, VPos::Top)),
                ))
                .map_err(|e| anyhow!("{e}"))?;
            }
        }
        if plot.log_y {
            for (v, text) in log_ticks(v0, v1) {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(u0, v), (u1, v)],
                        grid,
                    )))
                    .map_err(|e| anyhow!("{e}"))?;
                let (px, py) = chart.backend_coord(&(u0, v));
                root.draw(&Text::new(
                    text,
                    (px - 8, py),
                    label((HPos::Right, VPos::Center)),
                ))
                .map_err(|e| anyhow!("{e}"))?;
            }
        }

        for (i, (s, data)) in plot.series.iter().zip(&series).enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            let style = colour.stroke_width(2);
            if s.dashed {
                chart.draw_series(DashedLineSeries::new(data.clone(), 8, 5, style))
            } else {
                chart.draw_series(LineSeries::new(data.clone(), style))
            }
            .map_err(|e| anyhow!("{e}"))?;
            chart
                .draw_series(data.iter().map(|p| Circle::new(*p, 3, colour.filled())))
                .map_err(|e| anyhow!("{e}"))?;
        }
        // The legend, right of the plot on the root area (plotters' own clips to the plot).
        let (right, top) = chart.backend_coord(&(u1, v1));
        for (i, s) in plot.series.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            let (x, y) = (right + 16, top + 10 + 22 * i as i32);
            let segments: Vec<(i32, i32)> = if s.dashed {
                vec![(x, x + 10), (x + 15, x + 25)]
            } else {
                vec![(x, x + 25)]
            };
            for (a, b) in segments {
                root.draw(&PathElement::new(
                    vec![(a, y), (b, y)],
                    colour.stroke_width(2),
                ))
                .map_err(|e| anyhow!("{e}"))?;
            }
            root.draw(&Text::new(
                s.name.as_str(),
                (x + 32, y),
                label((HPos::Left, VPos::Center)),
            ))
            .map_err(|e| anyhow!("{e}"))?;
        }
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    Ok(svg)
}

/// Ticks of a log10 axis spanning [lo, hi] (in log10 units): 1, 2, 3, 5 × 10^k, labelled with
/// the value itself.
fn log_ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    let mut ticks = Vec::new();
    for k in (lo.floor() as i32 - 1)..=(hi.ceil() as i32) {
        for n in [1.0, 2.0, 3.0, 5.0] {
            let value = n * 10f64.powi(k);
            let u = value.log10();
            if (lo..=hi).contains(&u) {
                ticks.push((u, tick(value)));
            }
        }
    }
    ticks
}

/// The axis range of some values (already log10 on a log axis) with a 5 % margin; a single
/// value gets a range around it.
fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let span = if hi > lo { hi - lo } else { lo.abs().max(1.0) };
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// A tick label: few significant digits, whatever the decade.
fn tick(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.0e}");
    }
    let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plot(log_x: bool, log_y: bool) -> Plot {
        Plot {
            name: "p".into(),
            title: "σ vs d".into(),
            x_label: "distance (m)".into(),
            y_label: "σ (mm)".into(),
            log_x,
            log_y,
            series: vec![
                Series {
                    name: "largest".into(),
                    points: (2..=20)
                        .map(|d| (d as f64, 0.01 * (d * d) as f64))
                        .collect(),
                    dashed: false,
                },
                Series {
                    name: "smallest".into(),
                    points: (2..=20).map(|d| (d as f64, 0.02 * d as f64)).collect(),
                    dashed: true,
                },
            ],
        }
    }

    #[test]
    fn renders_every_axis_kind_with_text_and_no_font_library() {
        for (lx, ly) in [(true, true), (true, false), (false, true), (false, false)] {
            let svg = render_svg(&plot(lx, ly)).unwrap();
            assert!(svg.trim_start().starts_with("<svg"), "{}", &svg[..80]);
            assert!(svg.trim_end().ends_with("</svg>"));
            for text in ["σ vs d", "distance (m)", "largest", "smallest"] {
                assert!(svg.contains(text), "{text} missing");
            }
        }
    }

    #[test]
    fn an_empty_plot_is_refused() {
        let mut p = plot(true, true);
        for s in &mut p.series {
            s.points.iter_mut().for_each(|q| q.1 = 0.0);
        }
        assert!(render_svg(&p).is_err());
    }

    #[test]
    fn log_axes_get_round_ticks() {
        let ticks: Vec<String> = log_ticks(2f64.log10(), 20f64.log10())
            .into_iter()
            .map(|t| t.1)
            .collect();
        assert_eq!(ticks, ["2", "3", "5", "10", "20"]);
    }

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(2.0), "2");
        assert_eq!(tick(0.05), "0.05");
        assert_eq!(tick(12.5), "12.5");
        assert_eq!(tick(1500.0), "1500");
        assert_eq!(tick(2e-5), "2e-5");
    }
}
