//! The figures of a merged sweep: per plant, the mean gap to opt over x0
//! against sigma, a and N, and the cost-quality frontier (median step time
//! against the gap), drawn from the rows of the tidy table.

use std::fmt::Write as _;

use plotters::prelude::*;

use crate::controller::ControllerKind;
use crate::error::{Error, Result};
use crate::sweep::cell::COLUMNS;

/// A parameter of a point, for the gap figures: its name and its value.
type Param = (&'static str, fn(&Point) -> f64);

/// Per (cell, controller): what the figures plot.
#[derive(Clone, Debug)]
struct Point {
    plant: String,
    sigma: f64,
    a: f64,
    c: f64,
    horizon: f64,
    controller: String,
    /// Mean over x0 of the gap to opt, percent, and its standard error
    /// (`sqrt(sum se_i^2) / n`: the x0's use independent noise).
    gap: Option<(f64, f64)>,
    /// Median step time, microseconds.
    step_us: Option<f64>,
}

fn col(name: &str) -> usize {
    COLUMNS.iter().position(|c| *c == name).unwrap_or(0)
}

fn points(rows: &[&Vec<String>]) -> Vec<Point> {
    let f = |r: &Vec<String>, name: &str| r[col(name)].parse::<f64>().ok();
    let mut out: Vec<Point> = Vec::new();
    let mut sums: Vec<(f64, f64, usize, bool)> = Vec::new();
    let mut key_of: Vec<(String, String)> = Vec::new();
    for r in rows {
        let key = (r[col("cell_id")].clone(), r[col("controller")].clone());
        let k = match key_of.iter().position(|x| *x == key) {
            Some(k) => k,
            None => {
                key_of.push(key);
                out.push(Point {
                    plant: r[col("plant")].clone(),
                    // A plant of several states writes its standard deviations
                    // separated by spaces: the figures go by the first.
                    sigma: r[col("sigma")]
                        .split_whitespace()
                        .next()
                        .and_then(|t| t.parse::<f64>().ok())
                        .unwrap_or(f64::NAN),
                    a: f(r, "a").unwrap_or(f64::NAN),
                    c: f(r, "c").unwrap_or(f64::NAN),
                    horizon: f(r, "horizon").unwrap_or(f64::NAN),
                    controller: r[col("controller")].clone(),
                    gap: None,
                    step_us: f(r, "step_time_median_us"),
                });
                sums.push((0.0, 0.0, 0, true));
                out.len() - 1
            }
        };
        match (f(r, "gap_to_opt_pct"), f(r, "gap_to_opt_stderr_pct")) {
            (Some(g), Some(se)) => {
                sums[k].0 += g;
                sums[k].1 += se * se;
                sums[k].2 += 1;
            }
            _ => sums[k].3 = false,
        }
    }
    for (p, (g, se2, n, all)) in out.iter_mut().zip(sums) {
        if all && n > 0 {
            p.gap = Some((g / n as f64, se2.sqrt() / n as f64));
        }
    }
    out
}

/// The axes of the gap figures: name in file and caption, and the value.
type Axis = (&'static str, &'static str, fn(&Point) -> f64);

const AXES: [Axis; 3] = [
    ("sigma", "noise sigma", |p| p.sigma),
    ("a", "control weight a", |p| p.a),
    ("horizon", "horizon N", |p| p.horizon),
];

/// The distinct values, sorted; NaN (a parameter the plant does not have,
/// such as `a` of a plant in several dimensions) is no value.
fn distinct(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.filter(|x| !x.is_nan()).collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

fn color_of(name: &str) -> RGBColor {
    match ControllerKind::from_name(name) {
        Ok(k) => {
            let (r, g, b) = crate::palette::rgb(k);
            RGBColor(r, g, b)
        }
        Err(_) => RGBColor(90, 90, 90),
    }
}

/// Every figure as (file name, SVG), each skipped with a log line when its
/// axis has fewer than two values or there is no gap to plot.
pub fn figures(rows: &[&Vec<String>], log: &mut dyn FnMut(&str)) -> Result<Vec<(String, String)>> {
    let pts = points(rows);
    let mut out = Vec::new();
    let mut plants: Vec<&str> = Vec::new();
    for p in &pts {
        if !plants.contains(&p.plant.as_str()) {
            plants.push(&p.plant);
        }
    }
    for plant in plants {
        let mine: Vec<&Point> = pts.iter().filter(|p| p.plant == plant).collect();
        if mine.iter().all(|p| p.gap.is_none()) {
            log(&format!(
                "{plant}: no gap figures and no frontier (opt is not among the controllers)"
            ));
            continue;
        }
        for (name, label, get) in AXES {
            let values = distinct(mine.iter().map(|&p| get(p)));
            if values.len() < 2 {
                log(&format!(
                    "{plant}: no gap-vs-{name} figure ({label} has one value only)"
                ));
                continue;
            }
            out.push((
                format!("gap-vs-{name}-{plant}.svg"),
                gap_figure(plant, name, label, get, &mine)?,
            ));
        }
        let frontier: Vec<&Point> = mine
            .iter()
            .copied()
            .filter(|p| p.gap.is_some() && p.step_us.is_some_and(|t| t > 0.0))
            .collect();
        if frontier.len() < 2 {
            log(&format!(
                "{plant}: no frontier figure (fewer than two points)"
            ));
        } else {
            out.push((
                format!("time-vs-gap-{plant}.svg"),
                frontier_figure(plant, &frontier)?,
            ));
        }
    }
    Ok(out)
}

/// A series of a gap figure: one controller at one setting of the other
/// parameters.
struct Series {
    label: String,
    controller: String,
    shade: usize,
    points: Vec<(f64, f64, f64)>,
}

fn gap_figure(
    plant: &str,
    axis: &str,
    label: &str,
    get: fn(&Point) -> f64,
    pts: &[&Point],
) -> Result<String> {
    // The other parameters that vary for this plant go into the labels.
    let others: Vec<Param> = [
        ("sigma", (|p: &Point| p.sigma) as fn(&Point) -> f64),
        ("a", |p| p.a),
        ("c", |p| p.c),
        ("N", |p| p.horizon),
    ]
    .into_iter()
    .filter(|(n, _)| *n != axis && !(axis == "horizon" && *n == "N"))
    .filter(|(_, g)| distinct(pts.iter().map(|&p| g(p))).len() > 1)
    .collect();
    let mut series: Vec<Series> = Vec::new();
    let mut combos: Vec<Vec<u64>> = Vec::new();
    for &p in pts.iter().filter(|p| p.controller != "opt") {
        let Some((g, se)) = p.gap else { continue };
        let combo: Vec<u64> = others.iter().map(|(_, o)| o(p).to_bits()).collect();
        let shade = match combos.iter().position(|c| *c == combo) {
            Some(i) => i,
            None => {
                combos.push(combo);
                combos.len() - 1
            }
        };
        let mut label = p.controller.clone();
        for (n, o) in &others {
            let _ = write!(label, " {n}={}", o(p));
        }
        match series.iter_mut().find(|s| s.label == label) {
            Some(s) => s.points.push((get(p), g, se)),
            None => series.push(Series {
                label,
                controller: p.controller.clone(),
                shade,
                points: vec![(get(p), g, se)],
            }),
        }
    }
    for s in &mut series {
        s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let xs = distinct(pts.iter().map(|&p| get(p)));
    let (xmin, xmax) = (xs[0], xs[xs.len() - 1]);
    let (mut lo, mut hi) = (0.0f64, 0.0f64);
    for s in &series {
        for &(_, g, se) in &s.points {
            lo = lo.min(g - se);
            hi = hi.max(g + se);
        }
    }
    let pad = 0.08 * (hi - lo).max(1e-6);
    let xpad = 0.04 * (xmax - xmin);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{plant}: gap to opt against {label}"),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d((xmin - xpad)..(xmax + xpad), (lo - pad)..(hi + pad))
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(label)
            .y_desc("gap to opt, % (mean over x0, ±1 se)")
            .draw()
            .map_err(draw_err)?;
        for s in &series {
            let alpha = 1.0 - 0.6 * (s.shade as f64 / combos.len().max(1) as f64);
            let c = color_of(&s.controller).mix(alpha);
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().map(|&(x, g, _)| (x, g)),
                    c.stroke_width(2),
                ))
                .map_err(draw_err)?
                .label(s.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
            chart
                .draw_series(s.points.iter().map(|&(x, g, se)| {
                    PathElement::new(vec![(x, g - se), (x, g + se)], c.stroke_width(1))
                }))
                .map_err(draw_err)?;
            chart
                .draw_series(
                    s.points
                        .iter()
                        .map(|&(x, g, _)| Circle::new((x, g), 3, c.filled())),
                )
                .map_err(draw_err)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// Median step time (log scale) against the gap to opt: one point per cell
/// and controller, the cost-quality frontier.
fn frontier_figure(plant: &str, pts: &[&Point]) -> Result<String> {
    let gaps: Vec<f64> = pts.iter().filter_map(|p| p.gap.map(|g| g.0)).collect();
    let times: Vec<f64> = pts.iter().filter_map(|p| p.step_us).collect();
    let (gmin, gmax) = gaps
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &g| {
            (a.min(g), b.max(g))
        });
    let (tmin, tmax) = times
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| {
            (a.min(t), b.max(t))
        });
    let gpad = 0.06 * (gmax - gmin).max(1e-3);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{plant}: step time against gap to opt (every cell)"),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(
                (gmin - gpad)..(gmax + gpad),
                ((tmin / 1.5)..(tmax * 1.5)).log_scale(),
            )
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("gap to opt, % (mean over x0)")
            .y_desc("median step time, µs (log)")
            .draw()
            .map_err(draw_err)?;
        let mut names: Vec<&str> = Vec::new();
        for p in pts {
            if !names.contains(&p.controller.as_str()) {
                names.push(&p.controller);
            }
        }
        for name in names {
            let c = color_of(name);
            chart
                .draw_series(
                    pts.iter()
                        .filter(|p| p.controller == name)
                        .filter_map(|p| Some(Circle::new((p.gap?.0, p.step_us?), 4, c.filled()))),
                )
                .map_err(draw_err)?
                .label(name.to_string())
                .legend(move |(x, y)| Circle::new((x + 9, y), 4, c.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

fn draw_err<E: std::fmt::Debug>(e: E) -> Error {
    Error::Numerical(format!("drawing a figure: {e:?}"))
}
