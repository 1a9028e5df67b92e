//! The f0 editor's overlay: the expression with its cursor, a caret under a
//! syntax error, and the message.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, BorderType, Borders, Clear, Paragraph, Widget};

use super::format::{fmt_param, str_width, wrap};
use crate::tui::app::{App, F0Editor, Verdict};
use crate::tui::theme::THEME;

/// Lines the f0 editor gives a message at most (a plant check's message can
/// be long).
const EDITOR_MESSAGE_LINES: usize = 6;
/// What the f0 editor's input line starts with.
const EDITOR_PROMPT: &str = " f0(x) = ";

/// The f0 editor's message lines for an inner width: the syntax error, why
/// Enter was refused, or "ok" and what Enter does.
fn editor_message(app: &App, ed: &F0Editor, width: usize) -> Vec<Line<'static>> {
    let styled = |text: &str| -> Vec<Line<'static>> {
        wrap(text, width.saturating_sub(1))
            .into_iter()
            .take(EDITOR_MESSAGE_LINES)
            .map(|l| Line::styled(format!(" {l}"), THEME.error))
            .collect()
    };
    match &ed.verdict {
        Verdict::Parses => vec![Line::from(vec![
            Span::styled(" ok", THEME.ok),
            Span::styled(
                format!(
                    " · Enter runs it as plant custom: σ={}, the x0 grid of {}",
                    fmt_param(app.problem.sigma()),
                    app.problem.plant.name()
                ),
                THEME.dim,
            ),
        ])],
        Verdict::Syntax(e) => styled(&e.message),
        Verdict::Rejected(m) => styled(m),
    }
}

/// Where the f0 editor goes: the bottom rows of the screen, over the hint bar.
fn editor_area(area: Rect, message_lines: usize) -> Rect {
    let h = (message_lines as u16 + 4).min(area.height);
    Rect::new(area.x, area.bottom() - h, area.width, h)
}

/// The f0 editor (`f`), over the bottom of the screen: the expression with
/// its cursor (scrolled to keep the cursor in view), a caret line under a
/// syntax error, and the error, why Enter was refused, or "ok".
pub struct EditorOverlay<'a>(pub &'a App);

impl Widget for EditorOverlay<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let Some(ed) = &app.editor else {
            return;
        };
        let inner_w = area.width.saturating_sub(2) as usize;
        let message = editor_message(app, ed, inner_w);
        let r = editor_area(area, message.len());
        Clear.render(r, buf);

        let room = inner_w.saturating_sub(str_width(EDITOR_PROMPT)).max(3);
        let (input, caret) = input_lines(ed, room);
        let mut lines = vec![input, caret];
        lines.extend(message);
        Paragraph::new(lines)
            .style(THEME.popup)
            .block(
                Block::new()
                    .borders(Borders::ALL)
                    .border_type(BorderType::Rounded)
                    .border_style(THEME.message)
                    .title(Line::styled(
                        " Your own plant: x_{k+1} = f0(x_k) + u_k + w_k ",
                        THEME.title,
                    ))
                    .title_bottom(Line::styled(
                        " Enter: switch to it · Esc: cancel · ← → Home End: move ",
                        THEME.dim,
                    )),
            )
            .render(r, buf);
    }
}

/// The input line showing `room` characters of the text around the cursor
/// (with "…" where the text goes on), and the caret line under a syntax
/// error in that window (empty without one).
fn input_lines(ed: &F0Editor, room: usize) -> (Line<'static>, Line<'static>) {
    // The visible window of the text: [offset, offset + room) in
    // characters, one cell to spare for the cursor after the end.
    let chars: Vec<char> = ed
        .text
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    let n = chars.len();
    let offset = if n < room {
        0
    } else {
        ed.cursor.saturating_sub(room - 2).min(n + 1 - room)
    };
    let mut input = vec![Span::styled(EDITOR_PROMPT, THEME.header)];
    for rel in 0..room {
        let i = offset + rel;
        let more_left = rel == 0 && offset > 0;
        let more_right = rel == room - 1 && i + 1 < n;
        let (c, style) = if more_left || more_right {
            ('…', THEME.dim)
        } else if i < n {
            (chars[i], THEME.value)
        } else {
            (' ', THEME.popup)
        };
        let style = if i == ed.cursor { THEME.cursor } else { style };
        if i > n && i != ed.cursor {
            break;
        }
        input.push(Span::styled(c.to_string(), style));
    }
    let caret = match ed.error_span() {
        Some((col, w)) => {
            let lo = col.max(offset);
            let hi = (col + w).min(offset + room);
            let spaces = str_width(EDITOR_PROMPT) + lo.saturating_sub(offset);
            Line::styled(
                format!(
                    "{}{}",
                    " ".repeat(spaces),
                    "^".repeat(hi.saturating_sub(lo))
                ),
                THEME.error,
            )
        }
        None => Line::default(),
    };
    (Line::from(input), caret)
}
