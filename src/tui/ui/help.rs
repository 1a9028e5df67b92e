//! Help: the overlay listing every key (and how the UI itself performs),
//! and the hint bar at the bottom (with the status message).

use ratatui::buffer::Buffer;
use ratatui::layout::{Alignment, Rect};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, BorderType, Borders, Clear, Paragraph, Widget};

use crate::tui::app::App;
use crate::tui::theme::THEME;

pub(super) fn render_hints(app: &App, area: Rect, buf: &mut Buffer) {
    let n = app.rows.len();
    let toggle = if n >= 11 {
        "0-9,o".to_string()
    } else if n >= 10 {
        "0-9".to_string()
    } else {
        format!("1-{n}")
    };
    let hints: [(&str, &str); 12] = [
        ("?", "help"),
        ("q", "quit"),
        ("space", "pause"),
        (".", "step"),
        (&toggle, "toggle"),
        ("Tab", "view"),
        ("p", "plant"),
        ("s/S", "σ"),
        ("n/N", "horizon"),
        ("-/+", "speed"),
        ("r", "reset"),
        ("f", "f0"),
    ];
    let mut spans = Vec::new();
    for (k, what) in hints {
        spans.push(Span::styled(format!(" {k} "), THEME.key));
        spans.push(Span::styled(format!(" {what} "), THEME.hint));
    }
    Line::from(spans).render(area, buf);
    if let Some(msg) = &app.message {
        let text = format!(" {msg} ");
        let w = (text.chars().count() as u16).min(area.width);
        let r = Rect::new(area.right() - w, area.y, w, 1);
        Clear.render(r, buf);
        Line::styled(text, THEME.message)
            .alignment(Alignment::Right)
            .render(r, buf);
    }
}

/// Every key, as the help overlay lists it.
pub const KEYS: [(&str, &str); 19] = [
    ("q  Esc  Ctrl-C", "quit (Esc closes help first)"),
    ("?  F1", "show / hide this help"),
    ("Tab  v", "switch view (live / value function)"),
    ("space", "pause / resume"),
    (".", "single step (pauses)"),
    ("1-9, 0, o", "switch controller 1..11 on / off"),
    (
        "PgUp  PgDn",
        "scroll the rows when the switched-on ones do not fit",
    ),
    ("p", "switch plant (the built-ins, then yours); resets"),
    ("f", "edit f0: your own plant 'custom' (Enter runs it)"),
    ("s  S", "noise sigma down / up; resets"),
    ("x  X", "initial state x0 down / up; resets"),
    ("a  A", "control weight a halve / double; resets"),
    ("c  C", "target state c down / up; resets"),
    ("n  N", "horizon N down / up (1..12); resets"),
    ("b", "the controls' bounds on / off; resets"),
    ("-  +", "slower / faster (1 step/s .. max)"),
    (
        "r  e",
        "reset: episode 1, statistics cleared / and a new seed",
    ),
    ("←  →  [  ]", "value view: previous / next controller"),
    (
        "mouse",
        "click a row: switch it; a tab: open it; wheel: speed",
    ),
];

/// The keys that stand for the thesis' `a A` and `c C` lines on a plant of
/// several states or controls (whose cost is its own, so a and c are
/// refused there): which state and control the rows and charts show.
pub const VECTOR_KEYS: [(&str, &str); 2] = [
    ("i  I", "next / previous state shown in the rows and charts"),
    (
        "u  U",
        "next / previous control shown in the rows and charts",
    ),
];

/// The value view's keys on a plant of two states, where its map of `J_k`
/// shows one stage at a time: the controller, and the stage.
const VALUE_KEYS_2D: (&str, &str) = (
    "← → [ ] k K ↑ ↓",
    "value view: other controller / stage k of the J_k map",
);

/// The keys the help lists for `app`'s plant: [`KEYS`], with
/// [`VECTOR_KEYS`] in place of a and c on a plant of several states or
/// controls (the overlay keeps its height, which 80x24 has room for), and
/// with two states or more the phase plane among the views (with exactly
/// two, the value view's stage keys too).
pub fn keys_for(app: &App) -> Vec<(&'static str, &'static str)> {
    if !app.is_vector() {
        return KEYS.to_vec();
    }
    let phase = app.problem.states() >= 2;
    let plane = app.problem.states() == 2;
    KEYS.iter()
        .map(|&(k, what)| match k {
            "a  A" => VECTOR_KEYS[0],
            "c  C" => VECTOR_KEYS[1],
            "Tab  v" if phase => (k, "switch view (live / phase plane / value function)"),
            "←  →  [  ]" if plane => VALUE_KEYS_2D,
            _ => (k, what),
        })
        .collect()
}

/// The help overlay: every key, and how the UI itself is doing.
pub struct HelpOverlay<'a>(pub &'a App);

impl Widget for HelpOverlay<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let ui = &self.0.ui;
        let keys = keys_for(self.0);
        let w = area.width.min(78);
        let h = (keys.len() as u16 + 4).min(area.height);
        let popup = Rect::new(
            area.x + (area.width - w) / 2,
            area.y + (area.height - h) / 2,
            w,
            h,
        );
        Clear.render(popup, buf);
        let mut lines: Vec<Line> = keys
            .iter()
            .map(|(k, what)| {
                Line::from(vec![
                    Span::styled(format!(" {k:<16}"), THEME.message),
                    Span::styled(*what, THEME.popup),
                ])
            })
            .collect();
        let ms = |v: Option<f64>| v.map_or_else(|| "—".to_string(), |v| format!("{v:.1} ms"));
        lines.push(Line::styled(
            format!(
                " UI: {} fps, worst frame gap {}, last key to screen {}",
                ui.fps
                    .map_or_else(|| "—".to_string(), |f| format!("{f:.0}")),
                ms(ui.worst_frame_ms),
                ms(ui.key_latency_ms),
            ),
            THEME.header,
        ));
        lines.push(Line::styled(
            " gap: vs the best mean · ×init: step time / init's · thesis: Table 4.3",
            THEME.header,
        ));
        lines.push(Line::styled(
            " our init: the thesis' root by adaptive continuation, not its cost",
            THEME.header,
        ));
        Paragraph::new(lines)
            .style(THEME.popup)
            .block(
                Block::new()
                    .borders(Borders::ALL)
                    .border_type(BorderType::Double)
                    .border_style(THEME.message)
                    .title(Line::styled(" mpclab keys ", THEME.title))
                    .title_bottom(Line::styled(" ? or Esc closes ", THEME.dim)),
            )
            .render(popup, buf);
    }
}
