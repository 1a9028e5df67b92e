//! What the charts share: data ranges, padded bounds and axis labels.

use ratatui::text::Line;
use ratatui::widgets::Axis;

use crate::tui::theme::THEME;

/// `[min, max]` of the finite values, if any.
pub(super) fn range<'a>(values: impl IntoIterator<Item = &'a f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, &v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Chart bounds around `[lo, hi]` with a margin, never empty.
pub(super) fn padded(r: Option<(f64, f64)>) -> [f64; 2] {
    let (lo, hi) = r.unwrap_or((-1.0, 1.0));
    let span = hi - lo;
    let pad = if span > 1e-12 {
        0.05 * span
    } else {
        0.5 * lo.abs().max(1.0)
    };
    [lo - pad, hi + pad]
}

/// A chart axis in the theme's style: title, bounds and tick labels.
pub(super) fn chart_axis<'a>(title: &'a str, bounds: [f64; 2], labels: Vec<Line<'a>>) -> Axis<'a> {
    Axis::default()
        .title(title)
        .style(THEME.axis)
        .bounds(bounds)
        .labels(labels)
}

/// Three labels (ends and middle) with as many decimals as the span needs.
pub(super) fn axis_labels(b: [f64; 2]) -> Vec<Line<'static>> {
    let span = (b[1] - b[0]).abs();
    let decimals = if span > 0.0 && span.is_finite() {
        (2 - span.log10().floor() as i32).clamp(0, 6) as usize
    } else {
        2
    };
    let mid = 0.5 * (b[0] + b[1]);
    [b[0], mid, b[1]]
        .into_iter()
        .map(|v| {
            let s = format!("{v:.decimals$}");
            // "-0.00" reads as a sign error
            Line::from(if s.trim_start_matches(['-', '0', '.']).is_empty() {
                s.trim_start_matches('-').to_string()
            } else {
                s
            })
        })
        .collect()
}

/// Integer labels for a step axis 0..=n: the ends, and the middle when it
/// is an integer (ratatui spreads labels evenly, so only these sit right).
pub(super) fn stage_labels(n: usize) -> (Vec<Line<'static>>, [f64; 2]) {
    let mut labels = vec![Line::from("0")];
    if n % 2 == 0 && n > 0 {
        labels.push(Line::from((n / 2).to_string()));
    }
    labels.push(Line::from(n.to_string()));
    (labels, [0.0, n.max(1) as f64])
}
