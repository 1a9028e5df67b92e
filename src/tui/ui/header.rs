//! The header line: brand, plant and f0, the parameters, the run state and
//! the view tabs (whose columns the click regions reuse).

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::Widget;

use super::format::{fmt_param, fmt_vector, one_line, str_width, truncate};
use crate::tui::app::{App, View};
use crate::tui::theme::THEME;

/// The narrowest `f0` the header shows (with its "…"); below, it is left out.
const MIN_F0_WIDTH: usize = 4;

/// The header line and, where the tabs fit, their column ranges. The plant's
/// f0 goes in full when it fits (the brand goes first), else cut with "…";
/// the parameters and the run state on its right always keep their place.
pub(super) fn header_line(app: &App, width: u16) -> (Line<'static>, Vec<(View, u16, u16)>) {
    let p = &app.problem;
    let name = Span::styled(p.plant.name().to_string(), THEME.value);
    let state = run_state(app);
    let brand = Span::styled(" mpclab ", THEME.brand);
    let w = width as usize;
    // Without the seed when even the parameters do not fit (a long x0 of a
    // plant in several dimensions), so that the run state keeps its place.
    let mut spans_of_params = params(app, true);
    if name.width() + width_of(&spans_of_params) + state.width() > w {
        spans_of_params = params(app, false);
    }
    let params = spans_of_params;
    let base = name.width() + width_of(&params) + state.width();
    // The thesis' form shows f0; another plant its dynamics, `x1+ = ...`
    // or `dx1/dt = ...`.
    let (label, short_label, f0) = if p.plant.is_scalar_affine() {
        (" f0 = ", " f0=", one_line(p.plant.f0_source()))
    } else {
        (" ", " ", one_line(&p.plant.formula()))
    };
    let full = str_width(label) + str_width(&f0);
    let (with_brand, f0_spans) = if base + full + brand.width() < w {
        (true, Some((label, f0)))
    } else if base + full <= w {
        (false, Some((label, f0)))
    } else {
        let room = w.saturating_sub(base + str_width(short_label));
        let short =
            (room >= MIN_F0_WIDTH.min(str_width(&f0))).then(|| (short_label, truncate(&f0, room)));
        (false, short)
    };
    let mut spans = Vec::new();
    if with_brand {
        spans.push(brand);
        spans.push(Span::raw(" "));
    }
    spans.push(name);
    if let Some((label, f0)) = f0_spans {
        spans.push(Span::styled(label, THEME.header));
        spans.push(Span::styled(f0, THEME.value));
    }
    spans.extend(params);
    spans.push(state);
    let ranges = push_tabs(app, &mut spans, w);
    (Line::from(spans), ranges)
}

/// Cells the spans take.
fn width_of(spans: &[Span]) -> usize {
    spans.iter().map(Span::width).sum()
}

/// The problem's parameters, the seed (`with_seed`) and the position in the
/// episode. The noise is its standard deviation per state (with "corr."
/// when the states' noises are correlated); a and c only for the thesis'
/// cost form (another plant's cost is its own Q, R, P and targets).
fn params(app: &App, with_seed: bool) -> Vec<Span<'static>> {
    let p = &app.problem;
    let mut sigma = fmt_vector(p.noise.std());
    if !p.noise.is_diagonal() {
        sigma.push_str(" corr.");
    }
    let mut spans = vec![
        Span::styled(" σ=", THEME.header),
        Span::styled(sigma, THEME.value),
        Span::styled(" N=", THEME.header),
        Span::styled(p.horizon.to_string(), THEME.value),
    ];
    if p.is_thesis_form() {
        spans.extend([
            Span::styled(" a=", THEME.header),
            Span::styled(fmt_param(p.cost.a()), THEME.value),
            Span::styled(" c=", THEME.header),
            Span::styled(fmt_param(p.cost.c()), THEME.value),
        ]);
    }
    if p.is_bounded() {
        let b = &p.bounds;
        spans.extend([
            Span::styled(" u∈", THEME.header),
            Span::styled(b.text("×"), THEME.value),
        ]);
    }
    spans.extend([
        Span::styled(" x0=", THEME.header),
        Span::styled(fmt_vector(&app.x0), THEME.value),
    ]);
    if with_seed {
        spans.extend([
            Span::styled(" seed=", THEME.header),
            Span::styled(app.seed.to_string(), THEME.value),
        ]);
    }
    spans.extend([
        Span::styled(" │ ", THEME.border),
        Span::styled("episode ", THEME.header),
        Span::styled((app.episode + 1).to_string(), THEME.value),
        Span::styled(" k ", THEME.header),
        Span::styled(format!("{}/{}", app.k, app.steps), THEME.value),
        Span::styled(" │ ", THEME.border),
    ]);
    spans
}

/// Running or paused, at which speed.
fn run_state(app: &App) -> Span<'static> {
    let speed = match app.speed_steps_per_second() {
        Some(s) => format!("{s}/s"),
        None => "max".to_string(),
    };
    if app.paused {
        Span::styled(format!(" ⏸ paused ({speed}) "), THEME.paused)
    } else {
        Span::styled(format!("▶ {speed}"), THEME.running)
    }
}

/// The view tabs, right-aligned after `spans` in a line of `w` cells if
/// they fit (with two cells to spare), and their column ranges.
fn push_tabs(app: &App, spans: &mut Vec<Span<'static>>, w: usize) -> Vec<(View, u16, u16)> {
    let views = app.views();
    let tabs: Vec<Span> = views
        .iter()
        .map(|&v| {
            let style = if v == app.view {
                THEME.tab_active
            } else {
                THEME.tab
            };
            Span::styled(format!(" {} ", v.title()), style)
        })
        .collect();
    let used = width_of(spans);
    let tabs_width = width_of(&tabs) + tabs.len().saturating_sub(1);
    let mut ranges = Vec::new();
    if used + 2 + tabs_width <= w {
        let mut x = (w - tabs_width) as u16;
        spans.push(Span::raw(" ".repeat(w - tabs_width - used)));
        for (i, (tab, &v)) in tabs.into_iter().zip(views.iter()).enumerate() {
            if i > 0 {
                spans.push(Span::raw(" "));
                x += 1;
            }
            let tw = tab.width() as u16;
            ranges.push((v, x, x + tw));
            x += tw;
            spans.push(tab);
        }
    }
    ranges
}

pub(super) fn render_header(app: &App, area: Rect, buf: &mut Buffer) {
    let (line, _) = header_line(app, area.width);
    line.render(area, buf);
}
