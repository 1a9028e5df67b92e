//! What is logged, prepared: the stages of a spline-family call as point
//! sets and strips, and the problem as a text document.

use super::SPLINE_SAMPLES;
use crate::controller::StageView;
use crate::problem::Problem;

/// One stage of a spline-family call, ready to log.
pub(super) struct StageDraw {
    pub(super) k: usize,
    pub(super) grid: Vec<[f32; 2]>,
    pub(super) init: Vec<[f32; 2]>,
    pub(super) spline: Vec<[f32; 2]>,
}

/// The stages of one call, waiting for the step that tells their x0 (the
/// benchmark reports a call's stages before its step).
pub(super) struct PendingStages {
    pub(super) episode: u64,
    pub(super) step: usize,
    pub(super) stages: Vec<StageDraw>,
}

/// The latest step of a controller: (episode, step, x0 index).
pub(super) type LastStep = (u64, usize, usize);

/// The problem as a Markdown table: the thesis' plant, f0, sigma, N, a and
/// c for its form; for another problem the plant's states, controls,
/// dynamics and parameters, the noise, the horizon and the cost's matrices
/// and targets.
pub(super) fn problem_markdown(p: &Problem) -> String {
    if !p.is_thesis_form() {
        return problem_markdown_nd(p);
    }
    let mut out = format!(
        "# Problem\n\n| | |\n|---|---|\n| plant | {} |\n| f0(x) | `{}` |\n| sigma | {} |\n| horizon N | {} |\n| a | {} |\n| c | {} |\n",
        p.plant.name(),
        p.plant.f0_source(),
        p.noise.label(),
        p.horizon,
        p.cost.a(),
        p.cost.c()
    );
    if p.is_bounded() {
        out.push_str(&format!("| bounds | u in {} |\n", bounds_text(p)));
    }
    out
}

/// `[10, 100] x [-inf, 0]`.
fn bounds_text(p: &Problem) -> String {
    p.bounds.text(" x ")
}

fn problem_markdown_nd(p: &Problem) -> String {
    let plant = &p.plant;
    let (n, m) = (p.states(), p.controls());
    let cost = &p.cost;
    let mut rows: Vec<(&str, String)> = vec![("plant", plant.name().to_string())];
    if !plant.description().is_empty() {
        rows.push(("description", plant.description().to_string()));
    }
    rows.push(("states", plant.state_names().join(", ")));
    rows.push(("controls", plant.control_names().join(", ")));
    rows.push(("dynamics", format!("`{}`", plant.formula())));
    if !plant.parameters().is_empty() {
        let params: Vec<String> = plant
            .parameters()
            .iter()
            .map(|(k, v)| format!("{k} = {v}"))
            .collect();
        rows.push(("parameters", params.join(", ")));
    }
    rows.push(("sigma", p.noise.label()));
    rows.push(("horizon N", p.horizon.to_string()));
    rows.push(("Q", matrix(cost.q(), n)));
    rows.push(("R", matrix(cost.r(), m)));
    rows.push(("P", matrix(cost.p(), n)));
    rows.push(("x_ref", vector(cost.x_ref())));
    rows.push(("u_ref", vector(cost.u_ref())));
    if p.is_bounded() {
        rows.push(("bounds", format!("u in {}", bounds_text(p))));
    }
    let mut out = String::from("# Problem\n\n| | |\n|---|---|\n");
    for (k, v) in rows {
        // A `|` would end the table's cell.
        out.push_str(&format!("| {k} | {} |\n", v.replace('|', "\\|")));
    }
    out
}

/// An `n x n` row-major matrix: `diag(q1, q2)` when it is diagonal, else
/// its rows; one entry as a number.
fn matrix(a: &[f64], n: usize) -> String {
    if n == 1 {
        return format!("{}", a[0]);
    }
    let diagonal = (0..n).all(|i| (0..n).all(|j| i == j || a[i * n + j] == 0.0));
    if diagonal {
        let d: Vec<String> = (0..n).map(|i| format!("{}", a[i * n + i])).collect();
        return format!("diag({})", d.join(", "));
    }
    let rows: Vec<String> = a.chunks(n).map(vector_brackets).collect();
    format!("[{}]", rows.join(", "))
}

fn vector_brackets(v: &[f64]) -> String {
    let e: Vec<String> = v.iter().map(|x| format!("{x}")).collect();
    format!("[{}]", e.join(", "))
}

/// A vector as a state prints: `(x1, x2)`, one entry bare.
fn vector(v: &[f64]) -> String {
    if let [x] = v {
        return format!("{x}");
    }
    let e: Vec<String> = v.iter().map(|x| format!("{x}")).collect();
    format!("({})", e.join(", "))
}

pub(super) fn stage_draw(s: &StageView) -> StageDraw {
    let pt = |x: f64, y: f64| [x as f32, y as f32];
    let grid = s
        .points
        .iter()
        .zip(&s.values)
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(&x, &y)| pt(x, y))
        .collect();
    let (init, spline) = if s.has_spline() {
        let (lo, hi) = s.spline.domain();
        let init = s
            .init
            .iter()
            .filter(|x| (lo..=hi).contains(*x))
            .map(|&x| pt(x, s.spline.eval(x)))
            .filter(|p| p[1].is_finite())
            .collect();
        let spline = (0..SPLINE_SAMPLES)
            .map(|i| lo + (hi - lo) * i as f64 / (SPLINE_SAMPLES - 1) as f64)
            .map(|x| pt(x, s.spline.eval(x)))
            .filter(|p| p[1].is_finite())
            .collect();
        (init, spline)
    } else {
        (Vec::new(), Vec::new())
    };
    StageDraw {
        k: s.k,
        grid,
        init,
        spline,
    }
}
