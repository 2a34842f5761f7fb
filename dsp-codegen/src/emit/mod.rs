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

    /// The value of `x` in this type (round to nearest, as the runtime's encoder does), widened
    /// back to `f64` exactly.
    pub fn round(self, x: f64) -> f64 {
        match self {
            FloatType::F32 => f64::from(x as f32),
            FloatType::F64 => x,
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
pub struct NameError {
    /// The name as given.
    pub name: String,
    /// What is wrong with it.
    pub reason: String,
}

impl std::fmt::Display for NameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?} is not a valid name: {}", self.name, self.reason)
    }
}

impl std::error::Error for NameError {}

/// Identifiers the C standard reserves for its library (C11 7.31, "Future library
/// directions"; C23 7.33): a prefix and what may follow it. The generated functions are
/// `<name>_act` and its helpers, the macros `<NAME>_OBS_SIZE` and friends.
const RESERVED_FUNCTIONS: &[(&str, Next, &str)] = &[
    ("is", Next::Lower, "<ctype.h>"),
    ("to", Next::Lower, "<ctype.h>"),
    ("str", Next::Lower, "<stdlib.h> and <string.h>"),
    ("mem", Next::Lower, "<string.h>"),
    ("wcs", Next::Lower, "<string.h> and <wchar.h>"),
    ("atomic_", Next::Lower, "<stdatomic.h>"),
    ("memory_", Next::Lower, "<stdatomic.h>"),
    ("cnd_", Next::Lower, "<threads.h>"),
    ("mtx_", Next::Lower, "<threads.h>"),
    ("thrd_", Next::Lower, "<threads.h>"),
    ("tss_", Next::Lower, "<threads.h>"),
];
const RESERVED_MACROS: &[(&str, Next, &str)] = &[
    ("E", Next::UpperOrDigit, "<errno.h>"),
    ("FE_", Next::Upper, "<fenv.h>"),
    ("LC_", Next::Upper, "<locale.h>"),
    ("SIG", Next::Upper, "<signal.h>"),
    ("SIG_", Next::Upper, "<signal.h>"),
    ("PRI", Next::X, "<inttypes.h>"),
    ("SCN", Next::X, "<inttypes.h>"),
    ("ATOMIC_", Next::Upper, "<stdatomic.h>"),
    ("TIME_", Next::Upper, "<time.h>"),
    ("FLT_", Next::Upper, "<float.h>"),
    ("DBL_", Next::Upper, "<float.h>"),
    ("LDBL_", Next::Upper, "<float.h>"),
];

#[derive(Clone, Copy)]
enum Next {
    Lower,
    Upper,
    UpperOrDigit,
    /// `X` (the upper-case form of a name cannot have the lower-case letters also reserved).
    X,
}

impl Next {
    fn matches(self, c: char) -> bool {
        match self {
            Next::Lower => c.is_ascii_lowercase(),
            Next::Upper => c.is_ascii_uppercase(),
            Next::UpperOrDigit => c.is_ascii_uppercase() || c.is_ascii_digit(),
            Next::X => c == 'X',
        }
    }
}

impl Name {
    /// `name` if it is a valid identifier prefix: ASCII letters, digits and `_`, not starting
    /// with a digit or `__`, at most 40 characters.
    pub fn new(name: &str) -> Result<Name, NameError> {
        let fail = |reason: String| Err(NameError { name: name.to_string(), reason });
        let well_formed = name.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !well_formed {
            return fail("use letters, digits and '_', not starting with a digit".into());
        }
        if name.len() > 40 {
            return fail("at most 40 characters".into());
        }
        // C reserves identifiers starting with '_' (C11 7.1.3) at file scope, where `_x_act`
        // is, and `_X` starts `_X_H`; C++ (which includes the header) reserves every
        // identifier containing "__", which a trailing '_' makes of `x__act`.
        if name.starts_with('_') {
            return fail("identifiers starting with '_' are reserved in C (C11 7.1.3): start with a letter".into());
        }
        if name.contains("__") || name.ends_with('_') {
            return fail(format!(
                "`{name}_act` would contain \"__\", which C++ reserves (C++17 [lex.name]): no double or trailing '_'"
            ));
        }
        let reserved = |identifier: &str, table: &[(&'static str, Next, &'static str)]| {
            table.iter().find_map(|&(prefix, next, header)| {
                let rest = identifier.strip_prefix(prefix)?;
                rest.chars().next().filter(|&c| next.matches(c)).map(|_| (prefix, header))
            })
        };
        let function = format!("{name}_act");
        if let Some((prefix, header)) = reserved(&function, RESERVED_FUNCTIONS) {
            return fail(format!("`{function}` starts with `{prefix}`, reserved for {header} (C11 7.31)"));
        }
        let mut macros = vec![format!("{}_OBS_SIZE", name.to_ascii_uppercase())];
        macros.push(format!("{}_H", name.to_ascii_uppercase()));
        for m in &macros {
            if let Some((prefix, header)) = reserved(m, RESERVED_MACROS) {
                return fail(format!("`{m}` starts with `{prefix}`, reserved for {header} (C11 7.31, C23 7.33)"));
            }
        }
        Ok(Name(name.to_string()))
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

/// Lowers `expr` to steps in precision `float`. Every op whose operands are all constants is
/// computed here, by the runtime's op table in `float` (what the interpreter computes for that
/// subtree, since it reads no input), so the generated code holds no constant operation for
/// a compiler to fold with its own arithmetic. A folded constant can be NaN or infinite.
pub(crate) fn straight_line(expr: &Expr, float: FloatType) -> StraightLine {
    let terms = expr.terms();
    let mut lowering = Lowering { terms, at: 0, steps: Vec::new(), live: 0, max_live: 0, float };
    let result = lowering.lower();
    StraightLine { steps: lowering.steps, result, max_live: lowering.max_live }
}

struct Lowering<'t> {
    terms: &'t [Term],
    at: usize,
    steps: Vec<Step>,
    live: usize,
    max_live: usize,
    float: FloatType,
}

impl Lowering<'_> {
    fn lower(&mut self) -> Operand {
        let term = self.terms[self.at];
        self.at += 1;
        match term {
            Term::Input(i) => Operand::Input(i),
            Term::Const(c) => Operand::Const(self.float.round(c)),
            Term::Op(op) => {
                let args: Vec<Operand> = (0..op.arity()).map(|_| self.lower()).collect();
                if let Some(value) = fold(op, &args, self.float) {
                    return Operand::Const(value);
                }
                let consumed = args.iter().filter(|a| matches!(a, Operand::Temp(_))).count();
                self.live = self.live - consumed + 1;
                self.max_live = self.max_live.max(self.live);
                self.steps.push(Step { op, args });
                Operand::Temp(self.steps.len() - 1)
            }
        }
    }
}

/// `op` applied to constant operands in `float`, with the runtime's semantics; `None` if an
/// operand is not a constant.
fn fold(op: Op, args: &[Operand], float: FloatType) -> Option<f64> {
    let values: Vec<f64> =
        args.iter().map(|a| if let Operand::Const(c) = a { Some(*c) } else { None }).collect::<Option<_>>()?;
    fn apply<T: dsp_runtime::Precision>(op: Op, values: &[f64]) -> f64 {
        let v: Vec<T> = values.iter().map(|&x| T::from_f64(x)).collect();
        match v.as_slice() {
            [x] => op.apply_unary(*x).to_f64(),
            [a, b] => op.apply_binary(*a, *b).to_f64(),
            _ => unreachable!("ops have one or two operands"),
        }
    }
    Some(match float {
        FloatType::F32 => apply::<f32>(op, &values),
        FloatType::F64 => apply::<f64>(op, &values),
    })
}
