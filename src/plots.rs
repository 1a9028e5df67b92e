//! SVG figures of the Monte-Carlo value-function estimates over x0, one per
//! thesis figure of Chapter 4 (docs/ALGORITHMS.md#findings), drawn with plotters.

use plotters::prelude::*;

use crate::bench::CaseOutcome;
use crate::controller::ControllerKind;
use crate::error::{Error, Result};
use crate::problem::Plant;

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
                .find(|c| c.problem.plant == spec.plant && c.problem.sigma == sigma)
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
    let x0 = &case.report.x0;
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
