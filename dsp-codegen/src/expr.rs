//! Expressions as codegen and the trainer handle them: prefix terms with literal constants.
//!
//! The runtime's [`Token`] refers to constants by pool index; here a constant is its value, which
//! is what policy.json and infix text write. [`Expr::to_tokens`] turns one into the other.

use dsp_runtime::{Op, ProgramError, Token, check_program};

/// One prefix term. Two terms are equal when they compute the same: constants compare by their
/// bits, so `0` and `-0` differ (they do, in `1/x` or a clip to `[-0, 0]`).
#[derive(Clone, Copy, Debug)]
pub enum Term {
    /// An operator; its operands follow.
    Op(Op),
    /// 0-based: `Input(0)` is `s1`.
    Input(u8),
    /// A finite constant.
    Const(f64),
}

impl PartialEq for Term {
    fn eq(&self, other: &Term) -> bool {
        match (*self, *other) {
            (Term::Op(a), Term::Op(b)) => a == b,
            (Term::Input(a), Term::Input(b)) => a == b,
            (Term::Const(a), Term::Const(b)) => a.to_bits() == b.to_bits(),
            _ => false,
        }
    }
}

/// One program: terms in prefix order. Built only through validation ([`Expr::new`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Expr {
    terms: Vec<Term>,
    n_inputs: usize,
}

/// A constant pool shared by the programs of one policy: equal bit patterns share a slot.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ConstPool {
    values: Vec<f64>,
}

impl ConstPool {
    /// The slot of `value`, adding it if new.
    pub fn intern(&mut self, value: f64) -> u16 {
        let index = self.values.iter().position(|v| v.to_bits() == value.to_bits()).unwrap_or_else(|| {
            self.values.push(value);
            self.values.len() - 1
        });
        index as u16
    }

    /// The constants, by slot.
    pub fn values(&self) -> &[f64] {
        &self.values
    }
}

/// Why terms are not an expression.
#[derive(Clone, Debug, PartialEq)]
pub enum ExprError {
    /// The runtime's validation failed (position is the term index).
    Program(ProgramError),
    /// Constants must be finite.
    NonFiniteConst {
        /// The term's index.
        position: usize,
    },
    /// An input index beyond 255.
    TooManyInputs,
    /// A term below more than [`MAX_DEPTH`] operators.
    TooDeep {
        /// The term's index.
        position: usize,
    },
}

impl std::fmt::Display for ExprError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExprError::Program(e) => write!(f, "{e}"),
            ExprError::NonFiniteConst { position } => {
                write!(f, "token {position}: constants must be finite")
            }
            ExprError::TooManyInputs => write!(f, "more than 255 inputs"),
            ExprError::TooDeep { position } => {
                write!(
                    f,
                    "token {position} lies below more than {MAX_DEPTH} operators (every term of a long sum or product adds one)"
                )
            }
        }
    }
}

impl std::error::Error for ExprError {}

impl Expr {
    /// Validates `terms` as one expression over `n_inputs` inputs, with the runtime's rules.
    pub fn new(terms: Vec<Term>, n_inputs: usize) -> Result<Expr, ExprError> {
        if n_inputs > 255 {
            return Err(ExprError::TooManyInputs);
        }
        if let Some(position) = terms.iter().position(|t| matches!(t, Term::Const(c) if !c.is_finite())) {
            return Err(ExprError::NonFiniteConst { position });
        }
        let mut pool = ConstPool::default();
        let tokens = tokens_with(&terms, &mut pool);
        check_program(&tokens, n_inputs, pool.values().len()).map_err(ExprError::Program)?;
        if let Some(position) = too_deep(&terms) {
            return Err(ExprError::TooDeep { position });
        }
        Ok(Expr { terms, n_inputs })
    }

    /// The terms in prefix order.
    pub fn terms(&self) -> &[Term] {
        &self.terms
    }

    /// The observation size the expression was validated against.
    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }

    /// Runtime tokens, interning constants in `pool`.
    pub fn to_tokens(&self, pool: &mut ConstPool) -> Vec<Token> {
        tokens_with(&self.terms, pool)
    }

    /// The evaluation stack depth (what the runtime's scratch needs).
    pub fn stack_depth(&self) -> usize {
        let mut pool = ConstPool::default();
        let tokens = self.to_tokens(&mut pool);
        check_program(&tokens, self.n_inputs, pool.values().len()).map(|s| s.stack_depth).unwrap_or(0)
    }

    /// Number of operators.
    pub fn op_count(&self) -> usize {
        self.terms.iter().filter(|t| matches!(t, Term::Op(_))).count()
    }

    /// The ops used, each once, in op-table order.
    pub fn ops(&self) -> Vec<Op> {
        let mut ops: Vec<Op> = Op::ALL.iter().copied().filter(|op| self.terms.contains(&Term::Op(*op))).collect();
        ops.dedup();
        ops
    }

    /// The prefix token strings of policy.json: op names, `s1..sn`, shortest round-trip numbers.
    pub fn prefix_strings(&self) -> Vec<String> {
        self.terms.iter().map(term_string).collect()
    }

    /// Whether any op is computed by a math library function (`sin cos exp log tanh`), where C
    /// linked against a platform libm can differ from the runtime by an ulp.
    pub fn uses_transcendental(&self) -> bool {
        self.terms.iter().any(|t| matches!(t, Term::Op(op) if is_transcendental(*op)))
    }
}

/// Ops whose value comes from a libm function that is not correctly rounded.
pub fn is_transcendental(op: Op) -> bool {
    match op {
        Op::Sin | Op::Cos | Op::Exp | Op::Log | Op::Tanh => true,
        Op::Add | Op::Sub | Op::Mul | Op::Div | Op::Neg | Op::Abs | Op::Square | Op::Sqrt => false,
    }
}

/// The most operators a term of an expression may lie below. The printer, the emitters and the
/// infix parser walk expressions recursively: this bound keeps their stack use small (well
/// within a 1 MiB thread stack), and since printing an operator opens at most two levels of
/// nesting (a unary minus and a parenthesis), every expression prints as text that
/// [`crate::infix::parse`] reads back ([`crate::infix::MAX_NESTING`] is twice this).
pub const MAX_DEPTH: usize = 512;

/// The first term of a valid prefix program that lies below more than [`MAX_DEPTH`]
/// operators, if any; counted without recursion.
fn too_deep(terms: &[Term]) -> Option<usize> {
    // Operands still owed by each open operator, innermost last.
    let mut open: Vec<u8> = Vec::new();
    for (position, term) in terms.iter().enumerate() {
        if open.len() > MAX_DEPTH {
            return Some(position);
        }
        if let Some(owed) = open.last_mut() {
            *owed -= 1;
        }
        match term {
            Term::Op(op) => open.push(op.arity()),
            Term::Input(_) | Term::Const(_) => {}
        }
        while open.last() == Some(&0) {
            open.pop();
        }
    }
    None
}

fn tokens_with(terms: &[Term], pool: &mut ConstPool) -> Vec<Token> {
    terms
        .iter()
        .map(|t| match *t {
            Term::Op(op) => Token::Op(op),
            Term::Input(i) => Token::Input(i),
            Term::Const(c) => Token::Const(pool.intern(c)),
        })
        .collect()
}

/// The shortest decimal text that reads back as exactly `value` (`10`, `0.1`, `-2.5e-8`).
pub fn number_text(value: f64) -> String {
    let text = format!("{value:?}");
    match text.strip_suffix(".0") {
        Some(integer) => integer.to_string(),
        None => text,
    }
}

fn term_string(term: &Term) -> String {
    match *term {
        Term::Op(op) => op.name().to_string(),
        Term::Input(i) => format!("s{}", u16::from(i) + 1),
        Term::Const(c) => number_text(c),
    }
}

/// Reads one prefix token string: an op name, `s<k>` (k >= 1) or a number.
pub fn parse_term(text: &str) -> Option<Term> {
    if let Some(op) = Op::from_name(text) {
        return Some(Term::Op(op));
    }
    if let Some(k) = text.strip_prefix('s') {
        if !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()) && !k.starts_with('0') {
            let k: u16 = k.parse().ok()?;
            return (1..=256).contains(&k).then(|| Term::Input((k - 1) as u8));
        }
        return None;
    }
    let value: f64 = text.parse().ok()?;
    // Rust also reads "inf" and "NaN"; a constant must be a finite number written as digits.
    let numeric = text.bytes().all(|b| b.is_ascii_digit() || matches!(b, b'.' | b'e' | b'E' | b'+' | b'-'));
    (numeric && value.is_finite()).then_some(Term::Const(value))
}
