//! SVG figures, drawn with plotters (feature `plots`): the Monte-Carlo
//! value-function estimates over x0, one per thesis figure of Chapter 4
//! (docs/ALGORITHMS.md#findings), the frontier of `reproduce`, and the
//! figures of a merged sweep ([`sweep`]).

use plotters::prelude::*;

use crate::bench::CaseOutcome;
use crate::controller::ControllerKind;
use crate::error::{Error, Result};
use crate::problem::Plant;

pub mod sweep;

/// One thesis figure: two controllers compared over x0, one panel per sigma.
#[derive(Clone, Debug, PartialEq)]
pub struct FigureSpec {
    /// Thesis figure number, e.g. "4.10".
    pub id: &'static str,
    pub plant: Plant,
    pub sigmas: Vec<f64>,
    pub controllers: [ControllerKind; 2],
}

/// The thesis' Figures 4.4-4.18 whose findings are checked (docs/ALGORITHMS.md#findings).
pub fn thesis_figures() -> Vec<FigureSpec> {
    use ControllerKind::*;
    let all = |p: Plant| p.sigma_sweep().to_vec();
    let f = |id, plant, sigmas, a, b| FigureSpec {
        id,
        plant,
        sigmas,
        controllers: [a, b],
    };
    vec![
        f("4.4", Plant::sine(), all(Plant::sine()), Init, Static),
        f(
            "4.5",
            Plant::shifted_sine(),
            all(Plant::shifted_sine()),
            Init,
            Static,
        ),
        f("4.10", Plant::sine(), all(Plant::sine()), Init, Spline),
        f(
            "4.11",
            Plant::shifted_sine(),
            all(Plant::shifted_sine()),
            Init,
            Spline,
        ),
        f("4.12", Plant::shifted_sine(), vec![5.0], Spline, SplineUt),
        f("4.13", Plant::sine(), vec![0.1, 0.2], Init, SplineUtScaled),
        f("4.14", Plant::sine(), vec![0.2], Init, SplineUt),
        f("4.15", Plant::shifted_sine(), vec![3.0, 5.0], Spline, Dp11),
        f("4.16", Plant::sine(), all(Plant::sine()), Spline, Static),
        f(
            "4.17",
            Plant::shifted_sine(),
            all(Plant::shifted_sine()),
            Spline,
            Static,
        ),
        f("4.18", Plant::shifted_sine(), vec![3.0, 5.0], Spline, Dp202),
    ]
}

fn color(kind: ControllerKind) -> RGBColor {
    let (r, g, b) = crate::palette::rgb(kind);
    RGBColor(r, g, b)
}

/// The figure's file name, e.g. `fig4.10-sine.svg`.
pub fn file_name(spec: &FigureSpec) -> String {
    format!("fig{}-{}.svg", spec.id, spec.plant)
}

/// Renders `spec` from the finished cases into an SVG document.
pub fn render(spec: &FigureSpec, cases: &[CaseOutcome]) -> Result<String> {
    let mut svg = String::new();
    let panel_w = 520;
    {
        let width = panel_w * spec.sigmas.len() as u32;
        let root = SVGBackend::with_string(&mut svg, (width, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let panels = root.split_evenly((1, spec.sigmas.len()));
        for (panel, &sigma) in panels.iter().zip(&spec.sigmas) {
            let Some(case) = cases
                .iter()
                .find(|c| c.problem.plant == spec.plant && c.problem.sigma() == sigma)
            else {
                continue;
            };
            draw_panel(panel, spec, case, sigma)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

// One function: every series, band and the legend are drawn through one
// plotters chart context, whose generic type would have to be spelled out
// for each helper; the sections below are commented instead.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    spec: &FigureSpec,
    case: &CaseOutcome,
    sigma: f64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    // The thesis' figures: one state, x0 on the horizontal axis.
    let x0: Vec<f64> = case.report.x0.iter().map(|x| x.first()).collect();
    let mut shown: Vec<ControllerKind> = spec.controllers.to_vec();
    if case.result.controller(ControllerKind::Opt).is_some() {
        shown.push(ControllerKind::Opt);
    }
    let series: Vec<(ControllerKind, Vec<f64>, Vec<f64>)> = shown
        .iter()
        .filter_map(|&k| {
            let r = case.report.controller(k)?;
            Some((k, r.mean_cost.clone(), r.stderr.clone()))
        })
        .collect();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, m, se) in &series {
        for (v, e) in m.iter().zip(se) {
            lo = lo.min(v - e);
            hi = hi.max(v + e);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return Ok(());
    }
    let pad = 0.08 * (hi - lo).max(1e-9);
    let (xmin, xmax) = (x0[0], x0[x0.len() - 1]);
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("Fig {}: {} sigma = {}", spec.id, spec.plant, sigma),
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(xmin..xmax, (lo - pad)..(hi + pad))
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("x0")
        .y_desc("Monte-Carlo mean cost")
        .draw()
        .map_err(draw_err)?;
    for (k, mean, se) in &series {
        let c = color(*k);
        // +-1 standard error band.
        let mut band: Vec<(f64, f64)> = x0
            .iter()
            .zip(mean.iter().zip(se))
            .map(|(&x, (m, e))| (x, m + e))
            .collect();
        band.extend(
            x0.iter()
                .zip(mean.iter().zip(se))
                .rev()
                .map(|(&x, (m, e))| (x, m - e)),
        );
        chart
            .draw_series(std::iter::once(Polygon::new(band, c.mix(0.18).filled())))
            .map_err(draw_err)?;
        let style = if *k == ControllerKind::Opt {
            ShapeStyle::from(&c).stroke_width(1)
        } else {
            ShapeStyle::from(&c).stroke_width(2)
        };
        chart
            .draw_series(LineSeries::new(
                x0.iter().copied().zip(mean.iter().copied()),
                style,
            ))
            .map_err(draw_err)?
            .label(k.name())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
        chart
            .draw_series(
                x0.iter()
                    .zip(mean)
                    .map(|(&x, &m)| Circle::new((x, m), 3, c.filled())),
            )
            .map_err(draw_err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperMiddle)
        .draw()
        .map_err(draw_err)?;
    Ok(())
}

fn draw_err<E: std::fmt::Debug>(e: E) -> Error {
    Error::Numerical(format!("drawing a figure: {e:?}"))
}

/// The file name of the cost-quality frontier figure.
pub const FRONTIER_FILE: &str = "frontier.svg";

/// Gaps below this (percent) are drawn at it on the log axis.
const GAP_FLOOR: f64 = 0.01;

/// The cost-quality frontier: one point per controller per case, the median
/// step time relative to init (log axis) against the mean gap to `opt` in
/// percent (log axis; gaps at or below [`GAP_FLOOR`], including a controller
/// slightly better than the 5-step optimum in the 10-step closed loop, are
/// drawn at the floor). One panel per plant. Empty panels where `opt` did not run.
pub fn render_frontier(cases: &[CaseOutcome]) -> Result<String> {
    let mut svg = String::new();
    let plants: Vec<Plant> = cases.iter().fold(Vec::new(), |mut v, c| {
        if !v.contains(&c.problem.plant) {
            v.push(c.problem.plant.clone());
        }
        v
    });
    {
        let panels_n = plants.len().max(1);
        let root =
            SVGBackend::with_string(&mut svg, (620 * panels_n as u32, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let panels = root.split_evenly((1, panels_n));
        for (panel, plant) in panels.iter().zip(&plants) {
            let mine: Vec<&CaseOutcome> =
                cases.iter().filter(|c| &c.problem.plant == plant).collect();
            draw_frontier_panel(panel, plant, &mine)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

// One function for the same reason as draw_panel: one chart context.
fn draw_frontier_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    plant: &Plant,
    cases: &[&CaseOutcome],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    // (kind, sigma, relative time, gap) per point.
    let mut points: Vec<(ControllerKind, f64, f64, f64)> = Vec::new();
    for c in cases {
        for r in &c.report.controllers {
            let Ok(kind) = ControllerKind::from_name(r.name) else {
                continue;
            };
            if kind == ControllerKind::Opt {
                continue;
            }
            let (Some((gap, _)), Some(t)) =
                (crate::bench::mean_gap(&c.report, kind), r.relative_time)
            else {
                continue;
            };
            if t > 0.0 && t.is_finite() && gap.is_finite() {
                points.push((kind, c.problem.sigma(), t, gap.max(GAP_FLOOR)));
            }
        }
    }
    if points.is_empty() {
        return Ok(());
    }
    let (mut tlo, mut thi, mut ghi) = (f64::INFINITY, 0.0_f64, GAP_FLOOR);
    for &(_, _, t, g) in &points {
        tlo = tlo.min(t);
        thi = thi.max(t);
        ghi = ghi.max(g);
    }
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("Cost-quality frontier: {plant} (each sigma one point per controller)"),
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(
            ((tlo / 1.6)..(thi * 1.6)).log_scale(),
            ((GAP_FLOOR / 1.5)..(ghi * 2.0)).log_scale(),
        )
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("median step time / init's (log)")
        .y_desc(format!(
            "mean gap to opt, % (log; <= {GAP_FLOOR} drawn at {GAP_FLOOR})"
        ))
        .draw()
        .map_err(draw_err)?;
    let mut kinds: Vec<ControllerKind> = points.iter().map(|p| p.0).collect();
    kinds.sort();
    kinds.dedup();
    for kind in kinds {
        let c = color(kind);
        let mine: Vec<(f64, f64, f64)> = points
            .iter()
            .filter(|p| p.0 == kind)
            .map(|p| (p.1, p.2, p.3))
            .collect();
        // Today's methods as triangles, the thesis' controllers as discs.
        if kind.is_modern() {
            chart
                .draw_series(
                    mine.iter()
                        .map(|&(_, t, g)| TriangleMarker::new((t, g), 6, c.filled())),
                )
                .map_err(draw_err)?
                .label(format!("{} (today)", kind.name()))
                .legend(move |(x, y)| TriangleMarker::new((x + 6, y), 5, c.filled()));
        } else {
            chart
                .draw_series(
                    mine.iter()
                        .map(|&(_, t, g)| Circle::new((t, g), 4, c.filled())),
                )
                .map_err(draw_err)?
                .label(kind.name())
                .legend(move |(x, y)| Circle::new((x + 6, y), 4, c.filled()));
        }
        chart
            .draw_series(mine.iter().map(move |&(sigma, t, g)| {
                Text::new(
                    format!("{sigma}"),
                    (t, g),
                    ("sans-serif", 10).into_font().color(&c),
                )
            }))
            .map_err(draw_err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_err)?;
    Ok(())
}
