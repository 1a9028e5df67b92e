//! Formatting helpers: numbers, times and text cut or wrapped to the cells
//! a table column or an overlay has.

use ratatui::text::Span;

/// `v` with `sig` significant digits; "—" for non-finite values.
pub fn fmt_num(v: f64, sig: usize) -> String {
    if !v.is_finite() {
        return "—".to_string();
    }
    if v == 0.0 {
        return "0".to_string();
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-3..6).contains(&mag) {
        return format!("{:.*e}", sig.saturating_sub(1), v);
    }
    let decimals = (sig as i32 - 1 - mag).max(0) as usize;
    format!("{v:.decimals$}")
}

/// A time ratio in at most 5 characters.
pub(super) fn fmt_ratio(r: f64) -> String {
    if !r.is_finite() {
        "—".to_string()
    } else if r >= 100.0 {
        format!("{r:.0}")
    } else if r >= 10.0 {
        format!("{r:.1}")
    } else if r >= 0.995 {
        format!("{r:.2}")
    } else {
        format!("{r:.3}")
    }
}

pub(super) fn fmt_opt(v: Option<f64>, sig: usize) -> String {
    v.map_or_else(|| "—".to_string(), |v| fmt_num(v, sig))
}

/// A parameter as typed: shortest round-trip form ("0.2", "2", "-10").
pub(super) fn fmt_param(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        "—".to_string()
    }
}

/// A vector's entries rounded to 4 significant digits, each in its shortest
/// form: `(2.142, -1)`, so that a plant's x0 of `pi - 1` fits the header; one
/// entry as [`fmt_param`] writes it (the thesis' header keeps its numbers).
pub(super) fn fmt_vector(v: &[f64]) -> String {
    if let [x] = v {
        return fmt_param(*x);
    }
    let entries: Vec<String> = v
        .iter()
        .map(|&x| {
            if !x.is_finite() {
                return "—".to_string();
            }
            // Round-tripped through 4 significant digits in scientific
            // notation, then printed in the shortest form that reads back.
            let r: f64 = format!("{x:.3e}").parse().unwrap_or(x);
            format!("{}", if r == 0.0 { 0.0 } else { r })
        })
        .collect();
    format!("({})", entries.join(", "))
}

/// A duration in seconds, in µs, ms or s, with no space before the unit.
///
/// Not [`crate::report::duration`]: that one writes "80.0 µs" and goes down
/// to ns, for reports; the dashboard's 7-cell step and build columns want
/// this narrower form ("80.0µs", and "120µs" without the decimal from 100 µs
/// on), which the snapshots pin.
pub fn fmt_time(s: Option<f64>) -> String {
    match s {
        Some(s) if s.is_finite() && s >= 0.0 => {
            if s < 1e-4 {
                format!("{:.1}µs", s * 1e6)
            } else if s < 1e-3 {
                format!("{:.0}µs", s * 1e6)
            } else if s < 1.0 {
                format!("{:.2}ms", s * 1e3)
            } else {
                format!("{s:.2}s")
            }
        }
        _ => "—".to_string(),
    }
}

const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];

/// A one-line sparkline of the last `width` values on the scale `[lo, hi]`
/// (shared by all controllers, so rows compare).
pub fn sparkline(values: &[f64], lo: f64, hi: f64, width: usize) -> String {
    let start = values.len().saturating_sub(width);
    values[start..]
        .iter()
        .map(|&v| {
            if !v.is_finite() {
                ' '
            } else if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
                BARS[3]
            } else {
                let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
                BARS[((t * 7.0).round() as usize).min(7)]
            }
        })
        .collect()
}

/// Terminal cells `s` takes.
pub(super) fn str_width(s: &str) -> usize {
    Span::raw(s).width()
}

/// `s` cut to at most `max` cells, ending in "…" when cut.
pub(super) fn truncate(s: &str, max: usize) -> String {
    if str_width(s) <= max {
        return s.to_string();
    }
    let mut out = String::new();
    let mut used = 0;
    let mut buf = [0u8; 4];
    for c in s.chars() {
        let w = str_width(c.encode_utf8(&mut buf));
        if used + w + 1 > max {
            break;
        }
        out.push(c);
        used += w;
    }
    out.truncate(out.trim_end().len());
    out.push('…');
    out
}

/// `f0` for one line: control characters as spaces, runs of spaces as one.
pub(super) fn one_line(src: &str) -> String {
    src.split(|c: char| c.is_whitespace() || c.is_control())
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// `text` broken into lines of at most `width` cells: at its newlines, and
/// between words where a line would be too long (a word longer than a line
/// is cut).
pub(super) fn wrap(text: &str, width: usize) -> Vec<String> {
    let width = width.max(1);
    let mut lines = Vec::new();
    for para in text.lines() {
        let mut line = String::new();
        for word in para.split(' ') {
            let sep = usize::from(!line.is_empty());
            if !line.is_empty() && str_width(&line) + sep + str_width(word) > width {
                lines.push(std::mem::take(&mut line));
            }
            if !line.is_empty() {
                line.push(' ');
            }
            line.push_str(word);
            while str_width(&line) > width {
                let head: String = line.chars().take(width).collect();
                line = line.chars().skip(width).collect();
                lines.push(head);
            }
        }
        lines.push(line);
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncate_cuts_at_the_width_with_an_ellipsis() {
        assert_eq!(truncate("sin(x)", 6), "sin(x)");
        assert_eq!(truncate("sin(x)", 5), "sin(…");
        assert_eq!(truncate("x + sin(x)", 4), "x +…");
        assert_eq!(truncate("x + sin(x)", 3), "x…", "no space before the …");
        assert_eq!(truncate("π*x*x", 3), "π*…");
        assert!(str_width(&truncate("a very long expression", 7)) <= 7);
    }

    #[test]
    fn vectors_print_short_and_one_entry_as_a_parameter() {
        assert_eq!(fmt_vector(&[0.2]), "0.2");
        assert_eq!(fmt_vector(&[-10.0]), "-10");
        assert_eq!(
            fmt_vector(&[std::f64::consts::PI - 1.0, -1.0]),
            "(2.142, -1)"
        );
        assert_eq!(fmt_vector(&[0.3, 0.01]), "(0.3, 0.01)");
        assert_eq!(fmt_vector(&[-0.0, 19.6]), "(0, 19.6)");
        assert_eq!(fmt_vector(&[f64::NAN, 1e-7]), "(—, 0.0000001)");
    }

    #[test]
    fn one_line_collapses_whitespace() {
        assert_eq!(one_line("  x\t+\n  1 "), "x + 1");
        assert_eq!(one_line("sin(x)"), "sin(x)");
    }

    #[test]
    fn wrap_breaks_between_words_and_at_newlines() {
        assert_eq!(wrap("ab cd ef", 5), vec!["ab cd", "ef"]);
        assert_eq!(wrap("ab\ncd", 10), vec!["ab", "cd"]);
        assert_eq!(wrap("abcdefgh", 3), vec!["abc", "def", "gh"]);
        assert_eq!(wrap("", 3), Vec::<String>::new());
    }
}
