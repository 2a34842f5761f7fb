//! The code generators. Each walks the same expression trees, in post-order, so every backend
//! computes every op on the same operands as the interpreter.

// COptions::float and three CFiles fields have no docs yet; c.rs is being reworked in a
// separate change (issue 17), which documents them and removes this allow.
#[allow(missing_docs)]
pub mod c;
pub mod rust;

use dsp_runtime::Op;

use crate::expr::{Expr, Term};

/// The floating-point type generated code computes in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FloatType {
    /// `float` / `f32`: what a Cortex-M4F computes in hardware.
    #[default]
    F32,
    /// `double` / `f64`.
    F64,
}

impl FloatType {
    /// Bytes of one value.
    pub fn bytes(self) -> usize {
        match self {
            FloatType::F32 => 4,
            FloatType::F64 => 8,
        }
    }

    /// `f32` or `f64`.
    pub fn name(self) -> &'static str {
        match self {
            FloatType::F32 => "f32",
            FloatType::F64 => "f64",
        }
    }

    /// The exact value of an `f64` constant in this type (round to nearest), as shortest
    /// round-trip decimal text with a decimal point or exponent (`10.0`, `0.1`, `1e-7`).
    pub fn literal_digits(self, value: f64) -> String {
        match self {
            FloatType::F32 => format!("{:?}", value as f32),
            FloatType::F64 => format!("{value:?}"),
        }
    }
}

/// Why code could not be generated.
#[derive(Clone, Debug, PartialEq)]
pub enum EmitError {
    /// A constant or bound that is finite in `f64` overflows the generated type (`1e300` in
    /// `f32`); `path` is its place in policy.json.
    NotRepresentable {
        /// Where the value is in policy.json.
        path: String,
        /// The value.
        value: f64,
        /// The type it does not fit.
        float: FloatType,
    },
    /// The runtime path for generated Rust does not parse.
    RuntimePath {
        /// The path given.
        path: String,
        /// The parser's message.
        message: String,
    },
}

impl std::fmt::Display for EmitError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EmitError::NotRepresentable { path, value, float } => {
                write!(
                    f,
                    "{path}: {value:e} is not finite in {}; the policy cannot run in this precision",
                    float.name()
                )
            }
            EmitError::RuntimePath { path, message } => {
                write!(f, "runtime path {path:?}: {message}")
            }
        }
    }
}

impl std::error::Error for EmitError {}

/// Checks that every constant and bound of `policy` stays finite in `float`.
pub fn check_representable(policy: &crate::PolicyFile, float: FloatType) -> Result<(), EmitError> {
    let fits = |v: f64| match float {
        FloatType::F32 => (v as f32).is_finite(),
        FloatType::F64 => v.is_finite(),
    };
    for (i, &(lo, hi)) in policy.action_bounds.iter().enumerate() {
        for value in [lo, hi] {
            if !fits(value) {
                return Err(EmitError::NotRepresentable { path: format!("action_bounds[{i}]"), value, float });
            }
        }
    }
    for (i, e) in policy.actions.iter().enumerate() {
        for (k, t) in e.terms().iter().enumerate() {
            if let Term::Const(value) = *t {
                if !fits(value) {
                    return Err(EmitError::NotRepresentable {
                        path: format!("actions[{i}].prefix[{k}]"),
                        value,
                        float,
                    });
                }
            }
        }
    }
    Ok(())
}

/// A policy prefix for generated identifiers: a C and Rust identifier that is not a keyword.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Name(String);

/// Why a name cannot prefix generated identifiers.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NameError(pub String);

impl std::fmt::Display for NameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?} is not a valid name: use letters, digits and '_', not starting with a digit", self.0)
    }
}

impl std::error::Error for NameError {}

impl Name {
    /// `name` if it is a valid identifier prefix: ASCII letters, digits and `_`, not starting
    /// with a digit or `__`, at most 40 characters.
    pub fn new(name: &str) -> Result<Name, NameError> {
        let valid = name.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && !name.starts_with("__")
            && name.len() <= 40;
        if valid { Ok(Name(name.to_string())) } else { Err(NameError(name.to_string())) }
    }

    /// The name as given.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Default for Name {
    fn default() -> Self {
        Name("policy".to_string())
    }
}

/// An operand of a generated operation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Operand {
    Input(u8),
    Const(f64),
    /// A temporary, numbered in order of definition.
    Temp(usize),
}

/// One generated line: `temp = op(operands)`.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Step {
    pub op: Op,
    pub args: Vec<Operand>,
}

/// Straight-line code for one expression: steps in post-order, each defining the temporary
/// with its index; the result is `result`.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct StraightLine {
    pub steps: Vec<Step>,
    pub result: Operand,
    /// The most temporaries alive at once (defined and not yet consumed).
    pub max_live: usize,
}

pub(crate) fn straight_line(expr: &Expr) -> StraightLine {
    let terms = expr.terms();
    let mut steps = Vec::new();
    let mut at = 0;
    let mut live = 0;
    let mut max_live = 0;
    let result = lower(terms, &mut at, &mut steps, &mut live, &mut max_live);
    StraightLine { steps, result, max_live }
}

fn lower(terms: &[Term], at: &mut usize, steps: &mut Vec<Step>, live: &mut usize, max_live: &mut usize) -> Operand {
    let term = terms[*at];
    *at += 1;
    match term {
        Term::Input(i) => Operand::Input(i),
        Term::Const(c) => Operand::Const(c),
        Term::Op(op) => {
            let args: Vec<Operand> = (0..op.arity()).map(|_| lower(terms, at, steps, live, max_live)).collect();
            let consumed = args.iter().filter(|a| matches!(a, Operand::Temp(_))).count();
            *live = *live - consumed + 1;
            *max_live = (*max_live).max(*live);
            steps.push(Step { op, args });
            Operand::Temp(steps.len() - 1)
        }
    }
}
