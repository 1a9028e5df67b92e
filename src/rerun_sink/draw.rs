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

pub(super) fn problem_markdown(p: &Problem) -> String {
    format!(
        "# Problem\n\n| | |\n|---|---|\n| plant | {} |\n| f0(x) | `{}` |\n| sigma | {} |\n| horizon N | {} |\n| a | {} |\n| c | {} |\n",
        p.plant.name(),
        p.plant.f0_source(),
        p.noise.label(),
        p.horizon,
        p.cost.a(),
        p.cost.c()
    )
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
