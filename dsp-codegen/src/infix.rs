//! Infix text: `10*s3 + s4`, `-2*s2 - (8*s2 + 2*s3)/s1`, `sin(s2 + s4)`.
//!
//! Grammar (usual precedence, left-associative, unary minus binding tighter than `*`):
//!
//! ```text
//! sum     = product (("+" | "-") product)*
//! product = unary (("*" | "/") unary)*
//! unary   = "-" unary | atom
//! atom    = number | "s" digits | name "(" sum ")" | "(" sum ")"
//! ```
//!
//! A minus directly before a number is part of the number (`-2*s2` multiplies by the constant
//! -2); elsewhere it is the `neg` op. [`print`] writes exactly the tree it is given (it adds the
//! parentheses that floating-point non-associativity needs, `s1 + (s2 + s3)`), so printing and
//! parsing round-trip.

use dsp_runtime::{Notation, Op};

use crate::expr::{Expr, ExprError, Term, number_text};

/// A syntax error at a character position (0-based, counted in chars).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InfixError {
    /// Where the problem is, in chars from the start.
    pub position: usize,
    /// What the problem is.
    pub message: String,
}

impl std::fmt::Display for InfixError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "at character {}: {}", self.position, self.message)
    }
}

impl std::error::Error for InfixError {}

/// A parsed tree, before flattening into prefix terms; each node with the character position
/// of its token (an operator's symbol, a function's name, a number, an input).
enum Node {
    Leaf(Term, usize),
    Apply(Op, Vec<Node>, usize),
}

/// The deepest nesting of parentheses, calls and unary minus that [`parse`] reads: twice
/// [`crate::expr::MAX_DEPTH`], so that whatever an expression prints as reads back. The parser
/// recurses once per level, so the bound is what keeps hostile text from overflowing the
/// thread's stack; it is checked as the parser descends, before the next level.
pub const MAX_NESTING: usize = 2 * crate::expr::MAX_DEPTH;

/// Parses infix text into an expression over `n_inputs` inputs.
///
/// Text longer than a program may be ([`dsp_runtime::MAX_PROGRAM_TOKENS`] terms) or nested
/// deeper than [`MAX_NESTING`] is an error at the position where the limit is passed, found
/// while parsing, before the rest of the text is read.
pub fn parse(text: &str, n_inputs: usize) -> Result<Expr, InfixError> {
    let chars: Vec<char> = text.chars().collect();
    let mut parser = Parser { chars: &chars, at: 0, n_inputs, depth: 0, terms: 0 };
    parser.skip_space();
    if parser.at == chars.len() {
        return Err(parser.error("empty expression"));
    }
    let node = parser.sum()?;
    parser.skip_space();
    if parser.at < chars.len() {
        return Err(parser.error(&format!("unexpected {:?}", chars[parser.at])));
    }
    let mut terms = Vec::new();
    let mut positions = Vec::new();
    flatten(node, &mut terms, &mut positions);
    // The checks that run on the prefix terms (the evaluation stack's depth, the operators a
    // term lies below) name a term; the error names that term's character.
    Expr::new(terms, n_inputs).map_err(|e| {
        let term = match &e {
            ExprError::Program(p) => p.position,
            ExprError::NonFiniteConst { position } | ExprError::TooDeep { position } => *position,
            ExprError::TooManyInputs => 0,
        };
        InfixError { position: positions.get(term).copied().unwrap_or(0), message: e.to_string() }
    })
}

/// Appends the prefix terms of `node` to `out`, and the character position of each to
/// `positions`.
fn flatten(node: Node, out: &mut Vec<Term>, positions: &mut Vec<usize>) {
    match node {
        Node::Leaf(term, at) => {
            out.push(term);
            positions.push(at);
        }
        Node::Apply(op, args, at) => {
            out.push(Term::Op(op));
            positions.push(at);
            for arg in args {
                flatten(arg, out, positions);
            }
        }
    }
}

struct Parser<'c> {
    chars: &'c [char],
    at: usize,
    n_inputs: usize,
    /// Levels of nesting open at `at`.
    depth: usize,
    /// Terms made so far (each leaf and each operator is one prefix term).
    terms: usize,
}

impl Parser<'_> {
    fn error(&self, message: &str) -> InfixError {
        InfixError { position: self.at, message: message.to_string() }
    }

    /// Opens a level of nesting; [`Parser::leave`] closes it.
    fn enter(&mut self) -> Result<(), InfixError> {
        if self.depth == MAX_NESTING {
            return Err(
                self.error(&format!("nested deeper than {MAX_NESTING} levels (parentheses, calls and unary minus)"))
            );
        }
        self.depth += 1;
        Ok(())
    }

    fn leave(&mut self) {
        self.depth -= 1;
    }

    /// Counts one more term of the expression, made at `position`.
    fn term(&mut self, position: usize, node: Node) -> Result<Node, InfixError> {
        self.terms += 1;
        if self.terms > dsp_runtime::MAX_PROGRAM_TOKENS {
            return Err(InfixError {
                position,
                message: format!("more than {} terms, the most a program has", dsp_runtime::MAX_PROGRAM_TOKENS),
            });
        }
        Ok(node)
    }

    fn peek(&self) -> Option<char> {
        self.chars.get(self.at).copied()
    }

    fn skip_space(&mut self) {
        while self.peek().is_some_and(char::is_whitespace) {
            self.at += 1;
        }
    }

    fn binary_level(
        &mut self,
        precedence: u8,
        next: fn(&mut Self) -> Result<Node, InfixError>,
    ) -> Result<Node, InfixError> {
        let mut left = next(self)?;
        loop {
            self.skip_space();
            let Some(c) = self.peek() else {
                return Ok(left);
            };
            let Some(op) =
                Op::ALL.iter().copied().find(|op| op.notation() == Notation::Infix { symbol: c, precedence })
            else {
                return Ok(left);
            };
            let position = self.at;
            self.at += 1;
            let right = next(self)?;
            left = self.term(position, Node::Apply(op, vec![left, right], position))?;
        }
    }

    fn sum(&mut self) -> Result<Node, InfixError> {
        self.binary_level(1, Self::product)
    }

    fn product(&mut self) -> Result<Node, InfixError> {
        self.binary_level(2, Self::unary)
    }

    fn unary(&mut self) -> Result<Node, InfixError> {
        self.skip_space();
        if self.peek() == Some('-') {
            let position = self.at;
            self.at += 1;
            self.skip_space();
            if self.peek().is_some_and(|c| c.is_ascii_digit() || c == '.') {
                let Node::Leaf(Term::Const(value), _) = self.number()? else {
                    return Err(self.error("expected a number"));
                };
                // number() counted the literal already.
                return Ok(Node::Leaf(Term::Const(-value), position));
            }
            self.at = position;
            self.enter()?;
            self.at += 1;
            let operand = self.unary();
            self.leave();
            return self.term(position, Node::Apply(Op::Neg, vec![operand?], position));
        }
        self.atom()
    }

    fn atom(&mut self) -> Result<Node, InfixError> {
        self.skip_space();
        match self.peek() {
            None => Err(self.error("expression ends where an operand was expected")),
            Some('(') => {
                self.enter()?;
                self.at += 1;
                let inner = self.sum();
                self.leave();
                let inner = inner?;
                self.expect(')')?;
                Ok(inner)
            }
            Some(c) if c.is_ascii_digit() || c == '.' => self.number(),
            Some(c) if c.is_ascii_alphabetic() || c == '_' => self.name(),
            Some(c) => Err(self.error(&format!("unexpected {c:?}"))),
        }
    }

    fn expect(&mut self, wanted: char) -> Result<(), InfixError> {
        self.skip_space();
        if self.peek() == Some(wanted) {
            self.at += 1;
            Ok(())
        } else {
            match self.peek() {
                Some(c) => Err(self.error(&format!("expected {wanted:?}, found {c:?}"))),
                None => Err(self.error(&format!("expected {wanted:?} before the end"))),
            }
        }
    }

    fn number(&mut self) -> Result<Node, InfixError> {
        let start = self.at;
        let digits = |p: &mut Self| {
            while p.peek().is_some_and(|c| c.is_ascii_digit()) {
                p.at += 1;
            }
        };
        digits(self);
        if self.peek() == Some('.') {
            self.at += 1;
            digits(self);
        }
        if matches!(self.peek(), Some('e' | 'E')) {
            let mark = self.at;
            self.at += 1;
            if matches!(self.peek(), Some('+' | '-')) {
                self.at += 1;
            }
            if self.peek().is_some_and(|c| c.is_ascii_digit()) {
                digits(self);
            } else {
                self.at = mark; // `2e` is not an exponent; let the caller report what follows
            }
        }
        let text: String = self.chars[start..self.at].iter().collect();
        match text.parse::<f64>() {
            Ok(value) if value.is_finite() => self.term(start, Node::Leaf(Term::Const(value), start)),
            Ok(_) => Err(InfixError { position: start, message: format!("{} is not a finite number", shown(&text)) }),
            Err(_) => Err(InfixError { position: start, message: format!("{:?} is not a number", shown(&text)) }),
        }
    }

    fn name(&mut self) -> Result<Node, InfixError> {
        let start = self.at;
        while self.peek().is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
            self.at += 1;
        }
        let name: String = self.chars[start..self.at].iter().collect();
        if let Some(index) = name.strip_prefix('s').filter(|k| !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit())) {
            let k: usize = index.parse().unwrap_or(0);
            if k == 0 || index.starts_with('0') {
                return Err(InfixError {
                    position: start,
                    message: format!("{}: inputs are s1, s2, ...", shown(&name)),
                });
            }
            if k > self.n_inputs {
                return Err(InfixError {
                    position: start,
                    message: format!("{}: the observation has {} values", shown(&name), self.n_inputs),
                });
            }
            return self.term(start, Node::Leaf(Term::Input((k - 1) as u8), start));
        }
        // Every op can be called by name (`add(s1, s2)`, `neg(s1)`), not only the functions.
        let op = Op::from_name(&name)
            .ok_or_else(|| InfixError { position: start, message: format!("unknown function {:?}", shown(&name)) })?;
        self.skip_space();
        if self.peek() != Some('(') {
            return Err(self.error(&format!("expected '(' after {}", shown(&name))));
        }
        self.enter()?;
        self.at += 1;
        let args = self.arguments(op);
        self.leave();
        let args = args?;
        self.expect(')')?;
        self.term(start, Node::Apply(op, args, start))
    }

    /// The arguments of a call to `op`, after its opening parenthesis.
    fn arguments(&mut self, op: Op) -> Result<Vec<Node>, InfixError> {
        let mut args = vec![self.sum()?];
        for _ in 1..op.arity() {
            self.expect(',')?;
            args.push(self.sum()?);
        }
        Ok(args)
    }
}

/// How many characters of user text an error line quotes ([`excerpt`]).
pub const EXCERPT_CHARS: usize = 80;

/// User-given text for an error message, quoted, cut after `limit` characters so that a long
/// expression does not flood the terminal.
///
/// ```
/// use dsp_codegen::infix::excerpt;
/// assert_eq!(excerpt("s1 + s2", 20), "\"s1 + s2\"");
/// assert_eq!(excerpt("s1 + s2 + s3", 4), "\"s1 +\"... (8 more characters)");
/// ```
pub fn excerpt(text: &str, limit: usize) -> String {
    let mut chars = text.chars();
    let head: String = chars.by_ref().take(limit).collect();
    match chars.count() {
        0 => format!("{head:?}"),
        rest => format!("{head:?}... ({rest} more characters)"),
    }
}

/// A number or name from the text as an error message shows it: as it is when short, else an
/// [`excerpt`] of 40 characters, so that a 400-digit literal does not fill the message.
fn shown(text: &str) -> String {
    if text.chars().nth(40).is_some() { excerpt(text, 40) } else { text.to_string() }
}

/// Writes `expr` as infix text that [`parse`] reads back as the same expression.
pub fn print(expr: &Expr) -> String {
    let mut out = String::new();
    let mut at = 0;
    print_node(expr.terms(), &mut at, &mut out);
    out
}

/// How a printed subexpression binds, for deciding on parentheses.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Binding {
    Sum = 1,
    Product = 2,
    /// `-x` and negative literals.
    Unary = 3,
    /// inputs, non-negative literals, calls, parenthesized text.
    Atom = 4,
}

/// Prints the subexpression starting at `terms[*at]`, advances `*at` past it, and returns how
/// the printed text binds.
fn print_node(terms: &[Term], at: &mut usize, out: &mut String) -> Binding {
    let term = terms[*at];
    *at += 1;
    match term {
        Term::Input(i) => {
            out.push_str(&format!("s{}", u16::from(i) + 1));
            Binding::Atom
        }
        Term::Const(c) => {
            out.push_str(&number_text(c));
            if c.is_sign_negative() { Binding::Unary } else { Binding::Atom }
        }
        Term::Op(op) => match op.notation() {
            Notation::Call => {
                out.push_str(op.name());
                out.push('(');
                for k in 0..op.arity() {
                    if k > 0 {
                        out.push_str(", ");
                    }
                    print_node(terms, at, out);
                }
                out.push(')');
                Binding::Atom
            }
            Notation::Prefix { symbol } => {
                out.push(symbol);
                // `-x`, `--x`, `-f(x)` and `--2` read back as written; a sum or a product would
                // bind looser, and a positive literal would be absorbed into a negative one.
                let mut inner = String::new();
                let binding = print_node(terms, at, &mut inner);
                if binding >= Binding::Unary && !inner.starts_with(|c: char| c.is_ascii_digit()) {
                    out.push_str(&inner);
                } else {
                    out.push('(');
                    out.push_str(&inner);
                    out.push(')');
                }
                Binding::Unary
            }
            Notation::Infix { symbol, precedence } => {
                let level = if precedence == 1 { Binding::Sum } else { Binding::Product };
                let mut left = String::new();
                let left_binding = print_node(terms, at, &mut left);
                let mut right = String::new();
                let right_binding = print_node(terms, at, &mut right);
                push_operand(out, &left, left_binding < level);
                if level == Binding::Sum {
                    out.push(' ');
                    out.push(symbol);
                    out.push(' ');
                } else {
                    out.push(symbol);
                }
                // Left-associative: an equal-precedence right operand keeps its parentheses.
                push_operand(out, &right, right_binding <= level);
                level
            }
        },
    }
}

fn push_operand(out: &mut String, text: &str, parenthesize: bool) {
    if parenthesize {
        out.push('(');
        out.push_str(text);
        out.push(')');
    } else {
        out.push_str(text);
    }
}
