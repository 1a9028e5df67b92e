//! Lexer and recursive-descent parser (the canonical printer is in `print.rs`).

use super::ExprError;

/// Recursion guard for the parser (parentheses, unary signs, exponents).
const MAX_NESTING: usize = 200;
/// Height guard for the tree, which the later passes walk recursively.
const MAX_HEIGHT: usize = 512;

/// A one-argument function of the language.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Func {
    Sin,
    Cos,
    Tan,
    Exp,
    Ln,
    Sqrt,
    Tanh,
    Sinh,
    Cosh,
    Atan,
    Asin,
    Acos,
    Abs,
}

/// Every callable name, aliases included, in the order error messages list them.
const FUNCTIONS: &[(&str, Func)] = &[
    ("sin", Func::Sin),
    ("cos", Func::Cos),
    ("tan", Func::Tan),
    ("exp", Func::Exp),
    ("ln", Func::Ln),
    ("log", Func::Ln),
    ("sqrt", Func::Sqrt),
    ("tanh", Func::Tanh),
    ("sinh", Func::Sinh),
    ("cosh", Func::Cosh),
    ("atan", Func::Atan),
    ("asin", Func::Asin),
    ("acos", Func::Acos),
    ("abs", Func::Abs),
];

/// Whether `name` is a callable name of the language.
pub(super) fn is_function(name: &str) -> bool {
    Func::lookup(name).is_some()
}

/// Names that are values rather than functions.
const VALUE_NAMES: &[&str] = &["x", "pi", "e"];

impl Func {
    /// The canonical spelling (`log` prints as `ln`).
    pub(super) fn name(self) -> &'static str {
        match self {
            Func::Sin => "sin",
            Func::Cos => "cos",
            Func::Tan => "tan",
            Func::Exp => "exp",
            Func::Ln => "ln",
            Func::Sqrt => "sqrt",
            Func::Tanh => "tanh",
            Func::Sinh => "sinh",
            Func::Cosh => "cosh",
            Func::Atan => "atan",
            Func::Asin => "asin",
            Func::Acos => "acos",
            Func::Abs => "abs",
        }
    }

    pub(super) fn lookup(name: &str) -> Option<Func> {
        FUNCTIONS.iter().find(|(n, _)| *n == name).map(|&(_, f)| f)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
}

#[derive(Debug)]
pub(super) enum Kind {
    Num(f64),
    Pi,
    E,
    X,
    /// Variable `i` of a [`Scope`] (states, then controls, then parameters).
    Var(usize, Box<str>),
    Neg(Box<Node>),
    Bin(BinOp, Box<Node>, Box<Node>),
    Call(Func, Box<Node>),
}

/// A syntax-tree node with its byte span in the source.
#[derive(Debug)]
pub(super) struct Node {
    pub(super) kind: Kind,
    pub(super) start: usize,
    pub(super) end: usize,
    height: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Tok {
    Num(f64),
    Ident,
    Plus,
    Minus,
    Star,
    Slash,
    Caret,
    LParen,
    RParen,
    End,
}

#[derive(Clone, Copy, Debug)]
struct Token {
    tok: Tok,
    start: usize,
    end: usize,
}

impl Token {
    fn starts_operand(self) -> bool {
        matches!(self.tok, Tok::Num(_) | Tok::Ident | Tok::LParen)
    }
}

/// The names an expression in several variables may use, in the order of
/// [`Kind::Var`]'s index: a plant's states, controls and parameters.
pub(super) struct Scope<'n> {
    pub(super) names: &'n [&'n str],
}

/// Parses `src` into a tree; byte offsets refer to `src` itself (not trimmed).
pub(super) fn parse(src: &str) -> Result<Node, ExprError> {
    parse_in(src, None)
}

/// [`parse`] in `scope`'s names instead of the one variable `x` (`None`:
/// the one-variable language of `f0(x)`).
pub(super) fn parse_in(src: &str, scope: Option<&Scope<'_>>) -> Result<Node, ExprError> {
    let toks = lex(src)?;
    if toks.len() == 1 {
        let msg = if scope.is_some() {
            "empty expression"
        } else {
            "empty expression: write f0(x), e.g. 0.9*x + 0.1*sin(x)"
        };
        return Err(ExprError::new(msg, 0, 0));
    }
    let mut p = Parser {
        src,
        toks,
        pos: 0,
        nesting: 0,
        scope,
    };
    let node = p.sum()?;
    let t = p.peek();
    if t.tok != Tok::End {
        return Err(p.after_operand(t));
    }
    Ok(node)
}

fn lex(src: &str) -> Result<Vec<Token>, ExprError> {
    let bytes = src.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let start = i;
        let b = bytes[i];
        let tok = match b {
            b'+' => Tok::Plus,
            b'-' => Tok::Minus,
            b'*' if bytes.get(i + 1) == Some(&b'*') => {
                return Err(ExprError::new(
                    "'**' is not an operator; write '^' for powers, e.g. x^2",
                    i,
                    2,
                ));
            }
            b'*' => Tok::Star,
            b'/' => Tok::Slash,
            b'^' => Tok::Caret,
            b'(' => Tok::LParen,
            b')' => Tok::RParen,
            b'0'..=b'9' | b'.' => {
                let (tok, end) = lex_number(src, i)?;
                out.push(Token { tok, start, end });
                i = end;
                continue;
            }
            b'a'..=b'z' | b'A'..=b'Z' | b'_' => {
                while i < bytes.len() && (bytes[i].is_ascii_alphanumeric() || bytes[i] == b'_') {
                    i += 1;
                }
                out.push(Token {
                    tok: Tok::Ident,
                    start,
                    end: i,
                });
                continue;
            }
            _ => {
                let c = src[i..].chars().next().unwrap_or('\0');
                if c.is_whitespace() {
                    i += c.len_utf8();
                    continue;
                }
                return Err(ExprError::new(unexpected_char(c), i, c.len_utf8()));
            }
        };
        i += 1;
        out.push(Token { tok, start, end: i });
    }
    out.push(Token {
        tok: Tok::End,
        start: src.len(),
        end: src.len(),
    });
    Ok(out)
}

/// Scans digits and dots greedily so that `1.2.3` is reported whole, then an
/// exponent only when digits follow it, so that `2e` stays `2` then `e` (and
/// the parser can say "write 2*e").
fn lex_number(src: &str, start: usize) -> Result<(Tok, usize), ExprError> {
    let bytes = src.as_bytes();
    let digits_or_dots = |mut i: usize| {
        while i < bytes.len() && (bytes[i].is_ascii_digit() || bytes[i] == b'.') {
            i += 1;
        }
        i
    };
    let mut i = digits_or_dots(start);
    if i < bytes.len() && (bytes[i] == b'e' || bytes[i] == b'E') {
        let mut j = i + 1;
        if j < bytes.len() && (bytes[j] == b'+' || bytes[j] == b'-') {
            j += 1;
        }
        if j < bytes.len() && bytes[j].is_ascii_digit() {
            i = digits_or_dots(j);
        }
    }
    let text = &src[start..i];
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok((Tok::Num(v), i)),
        Ok(_) => Err(ExprError::new(
            format!("number '{text}' is too large: it is not a finite f64"),
            start,
            i - start,
        )),
        Err(_) => Err(ExprError::new(
            format!("malformed number '{text}'"),
            start,
            i - start,
        )),
    }
}

fn unexpected_char(c: char) -> String {
    match c {
        ',' => "unexpected ','; functions take exactly one argument".into(),
        '[' | ']' | '{' | '}' => {
            format!("unexpected '{c}'; use round parentheses ( ) for grouping")
        }
        '×' | '·' | '⋅' | '∗' => {
            format!("unexpected character '{c}'; write '*' for multiplication")
        }
        '÷' => "unexpected character '÷'; write '/' for division".into(),
        '−' | '–' | '—' => format!("unexpected character '{c}'; write '-' for minus"),
        '²' => "unexpected character '²'; write ^2 for a square".into(),
        '³' => "unexpected character '³'; write ^3 for a cube".into(),
        'π' => "unexpected character 'π'; write pi".into(),
        '=' => "unexpected '='; give only the right-hand side f0(x), e.g. 0.9*x + sin(x)".into(),
        _ => format!("unexpected character '{c}'"),
    }
}

struct Parser<'a> {
    src: &'a str,
    toks: Vec<Token>,
    pos: usize,
    nesting: usize,
    scope: Option<&'a Scope<'a>>,
}

impl Parser<'_> {
    fn peek(&self) -> Token {
        self.toks[self.pos]
    }

    fn bump(&mut self) -> Token {
        let t = self.toks[self.pos];
        if t.tok != Tok::End {
            self.pos += 1;
        }
        t
    }

    fn text(&self, t: Token) -> &str {
        &self.src[t.start..t.end]
    }

    fn node(kind: Kind, start: usize, end: usize, height: usize) -> Node {
        Node {
            kind,
            start,
            end,
            height,
        }
    }

    fn binary(&self, op: BinOp, l: Node, r: Node, op_tok: Token) -> Result<Node, ExprError> {
        let height = 1 + l.height.max(r.height);
        if height > MAX_HEIGHT {
            return Err(ExprError::new(
                format!("expression is too large: more than {MAX_HEIGHT} nested operations"),
                op_tok.start,
                op_tok.end - op_tok.start,
            ));
        }
        let (start, end) = (l.start, r.end);
        Ok(Self::node(
            Kind::Bin(op, Box::new(l), Box::new(r)),
            start,
            end,
            height,
        ))
    }

    /// sum := product (('+' | '-') product)*
    fn sum(&mut self) -> Result<Node, ExprError> {
        let mut lhs = self.product()?;
        loop {
            let op = match self.peek().tok {
                Tok::Plus => BinOp::Add,
                Tok::Minus => BinOp::Sub,
                _ => return Ok(lhs),
            };
            let t = self.bump();
            let rhs = self.product()?;
            lhs = self.binary(op, lhs, rhs, t)?;
        }
    }

    /// product := unary (('*' | '/') unary)*
    fn product(&mut self) -> Result<Node, ExprError> {
        let mut lhs = self.unary()?;
        loop {
            let op = match self.peek().tok {
                Tok::Star => BinOp::Mul,
                Tok::Slash => BinOp::Div,
                _ => return Ok(lhs),
            };
            let t = self.bump();
            let rhs = self.unary()?;
            lhs = self.binary(op, lhs, rhs, t)?;
        }
    }

    /// unary := ('-' | '+') unary | power
    ///
    /// Every recursive path of the grammar passes through here, so the
    /// nesting guard lives here.
    fn unary(&mut self) -> Result<Node, ExprError> {
        self.nesting += 1;
        if self.nesting > MAX_NESTING {
            let t = self.peek();
            return Err(ExprError::new(
                format!("expression is nested too deeply (more than {MAX_NESTING} levels)"),
                t.start,
                t.end - t.start,
            ));
        }
        let t = self.peek();
        let result = match t.tok {
            Tok::Minus => {
                self.bump();
                self.unary().and_then(|a| {
                    let (end, height) = (a.end, a.height + 1);
                    if height > MAX_HEIGHT {
                        return Err(ExprError::new(
                            format!(
                                "expression is too large: more than {MAX_HEIGHT} nested operations"
                            ),
                            t.start,
                            1,
                        ));
                    }
                    Ok(Self::node(Kind::Neg(Box::new(a)), t.start, end, height))
                })
            }
            Tok::Plus => {
                self.bump();
                self.unary()
            }
            _ => self.power(),
        };
        self.nesting -= 1;
        result
    }

    /// power := primary ('^' unary)?  — right-associative, and the exponent
    /// may be signed (`2^-x`), while `-x^2` stays `-(x^2)`.
    fn power(&mut self) -> Result<Node, ExprError> {
        let base = self.primary()?;
        if self.peek().tok != Tok::Caret {
            return Ok(base);
        }
        let t = self.bump();
        let exponent = self.unary()?;
        self.binary(BinOp::Pow, base, exponent, t)
    }

    /// primary := number | name | name '(' sum ')' | '(' sum ')'
    fn primary(&mut self) -> Result<Node, ExprError> {
        let t = self.peek();
        match t.tok {
            Tok::Num(v) => {
                self.bump();
                Ok(Self::node(Kind::Num(v), t.start, t.end, 0))
            }
            Tok::Ident => {
                self.bump();
                self.name(t)
            }
            Tok::LParen => {
                self.bump();
                let inner = self.sum()?;
                self.close(t)?;
                Ok(inner)
            }
            _ => Err(self.missing_operand(t)),
        }
    }

    fn name(&mut self, t: Token) -> Result<Node, ExprError> {
        let name = self.text(t);
        let declared = self
            .scope
            .and_then(|s| s.names.iter().position(|n| *n == name));
        let value = match (declared, name) {
            (Some(i), _) => Some(Kind::Var(i, name.into())),
            (None, "x") if self.scope.is_none() => Some(Kind::X),
            (None, "pi") => Some(Kind::Pi),
            (None, "e") => Some(Kind::E),
            _ => None,
        };
        if let Some(kind) = value {
            let next = self.peek();
            if next.tok == Tok::LParen {
                let what = if matches!(kind, Kind::X | Kind::Var(..)) {
                    "the variable".to_string()
                } else {
                    "a constant".to_string()
                };
                return Err(ExprError::new(
                    format!("'{name}' is {what}, not a function; to multiply, write {name}*(...)"),
                    t.start,
                    next.end - t.start,
                ));
            }
            return Ok(Self::node(kind, t.start, t.end, 0));
        }
        let Some(func) = Func::lookup(name) else {
            return Err(unknown_name(name, t, self.scope));
        };
        let open = self.peek();
        if open.tok != Tok::LParen {
            let hint = match open.tok {
                Tok::Num(_) | Tok::Ident => format!("{name}({})", self.text(open)),
                _ => format!("{name}(...)"),
            };
            return Err(ExprError::new(
                format!("function '{name}' needs parentheses around its argument: write {hint}"),
                t.start,
                t.end - t.start,
            ));
        }
        self.bump();
        let arg = self.sum()?;
        let close = self.close(open)?;
        let height = arg.height + 1;
        Ok(Self::node(
            Kind::Call(func, Box::new(arg)),
            t.start,
            close.end,
            height,
        ))
    }

    /// Expects the ')' matching `open`.
    fn close(&mut self, open: Token) -> Result<Token, ExprError> {
        let t = self.peek();
        match t.tok {
            Tok::RParen => Ok(self.bump()),
            Tok::End => Err(ExprError::new(
                "unmatched '(': it is never closed; add ')'",
                open.start,
                1,
            )),
            _ => Err(self.after_operand(t)),
        }
    }

    /// `t` follows a complete operand where an operator, ')' or the end was
    /// expected.
    fn after_operand(&self, t: Token) -> ExprError {
        let len = t.end - t.start;
        match t.tok {
            Tok::RParen => ExprError::new("unmatched ')': no '(' opens it", t.start, len),
            _ if t.starts_operand() => {
                let prev = self.toks[self.pos - 1];
                let left = match prev.tok {
                    Tok::Num(_) | Tok::Ident => self.text(prev).to_string(),
                    _ => "(...)".to_string(),
                };
                let right = match t.tok {
                    Tok::Ident if Func::lookup(self.text(t)).is_some() => {
                        format!("{}(...)", self.text(t))
                    }
                    Tok::Num(_) | Tok::Ident => self.text(t).to_string(),
                    _ => "(...)".to_string(),
                };
                ExprError::new(
                    format!(
                        "missing operator before '{}': implicit multiplication is not supported; write {left}*{right}",
                        self.text(t)
                    ),
                    t.start,
                    len,
                )
            }
            _ => ExprError::new(
                format!(
                    "unexpected '{}' after the end of the expression",
                    self.text(t)
                ),
                t.start,
                len,
            ),
        }
    }

    /// An operand was expected but `t` was found.
    fn missing_operand(&self, t: Token) -> ExprError {
        const WANT: &str = "expected a number, x, a function or '('";
        let prev = if self.pos > 0 {
            Some(self.toks[self.pos - 1])
        } else {
            None
        };
        if let (Tok::RParen, Some(p)) = (t.tok, prev) {
            if p.tok == Tok::LParen {
                return ExprError::new(
                    "empty parentheses: expected an expression inside",
                    p.start,
                    t.end - p.start,
                );
            }
        }
        let after = match prev {
            Some(p)
                if p.tok == Tok::LParen
                    && self.pos >= 2
                    && self.toks[self.pos - 2].tok == Tok::Ident =>
            {
                format!("after '{}('", self.text(self.toks[self.pos - 2]))
            }
            Some(p) => format!("after '{}'", self.text(p)),
            None => "at the start".to_string(),
        };
        if t.tok == Tok::End {
            ExprError::new(format!("{WANT} {after}"), t.start, 0)
        } else {
            ExprError::new(
                format!("{WANT} {after}, found '{}'", self.text(t)),
                t.start,
                t.end - t.start,
            )
        }
    }
}

fn unknown_name(name: &str, t: Token, scope: Option<&Scope<'_>>) -> ExprError {
    let values: Vec<&str> = match scope {
        Some(s) => s.names.iter().copied().chain(["pi", "e"]).collect(),
        None => VALUE_NAMES.to_vec(),
    };
    let mut known = values.clone();
    known.extend(FUNCTIONS.iter().map(|(n, _)| *n));
    let mut message = format!("unknown name '{name}'");
    let stem = name.trim_end_matches(|c: char| c.is_ascii_digit());
    if stem.len() < name.len() && values.contains(&stem) {
        let digits = &name[stem.len()..];
        message.push_str(&format!(
            "; implicit multiplication is not supported: write {stem}*{digits} (or {stem}^{digits} for a power);"
        ));
    } else if let Some(s) = suggest(name, &known) {
        message.push_str(&format!("; did you mean '{s}'?"));
        if s.eq_ignore_ascii_case(name) {
            message.push_str(" (names are case-sensitive)");
        }
    } else {
        message.push(';');
    }
    message.push_str(&format!(" known: {}", known.join(", ")));
    ExprError::new(message, t.start, t.end - t.start)
}

/// The closest known name within edit distance 2 and at most half the name's
/// length, so that `y` is not "corrected" to `x` nor `foo` to `cos`.
pub(crate) fn suggest<'k>(name: &str, known: &[&'k str]) -> Option<&'k str> {
    if let Some(k) = known.iter().find(|k| k.eq_ignore_ascii_case(name)) {
        return Some(k);
    }
    known
        .iter()
        .map(|k| (edit_distance(name, k), *k))
        .filter(|&(d, _)| d <= 2 && 2 * d <= name.len())
        .min_by_key(|&(d, _)| d)
        .map(|(_, k)| k)
}

/// Optimal-string-alignment distance: insertions, deletions, substitutions
/// and adjacent transpositions (`sni` -> `sin` is 1).
fn edit_distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    let w = b.len() + 1;
    let mut d = vec![0usize; (a.len() + 1) * w];
    for i in 0..=a.len() {
        d[i * w] = i;
    }
    for (j, cell) in d.iter_mut().enumerate().take(w) {
        *cell = j;
    }
    for i in 1..=a.len() {
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            let mut v = (d[(i - 1) * w + j] + 1)
                .min(d[i * w + j - 1] + 1)
                .min(d[(i - 1) * w + j - 1] + cost);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                v = v.min(d[(i - 2) * w + j - 2] + 1);
            }
            d[i * w + j] = v;
        }
    }
    d[a.len() * w + b.len()]
}
