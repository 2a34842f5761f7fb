//! Random policies and observations for the differential tests and fuzzers, biased towards the
//! values where implementations disagree: signed zeros, infinities, NaN, subnormals, huge
//! values, and points next to the poles of `log` and `/`.
//!
//! Driven by `arbitrary::Unstructured`, so a fuzzer's bytes and a seeded stream of bytes give
//! policies the same way. This file is also compiled into `build.rs` (which generates Rust for
//! a fixed set of random policies), so it may depend only on dsp-codegen, dsp-runtime and
//! arbitrary.

use arbitrary::{Result, Unstructured};
use dsp_codegen::{Expr, PolicyFile, Term};
use dsp_runtime::Op;

/// Values that expose differences; the non-finite ones only ever appear as inputs.
pub const SPECIAL_VALUES: &[f64] = &[
    0.0,
    -0.0,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f64::NAN,
    1.0,
    -1.0,
    0.5,
    2.0,
    std::f64::consts::PI,
    5e-324,
    -5e-324,
    1e-45,
    1.1754943508222875e-38,
    2.2250738585072014e-308,
    1e-300,
    1e-7,
    -1e-7,
    1.0000001,
    0.9999999,
    1e30,
    -1e30,
    3.4028234663852886e38,
    1e300,
    -1e300,
    88.72,
    89.0,
    709.78,
    710.0,
    -745.2,
];

/// An observation value: half the time a special value, otherwise spread over magnitudes.
pub fn value(u: &mut Unstructured<'_>) -> Result<f64> {
    if u.ratio(1, 2)? {
        return Ok(*u.choose(SPECIAL_VALUES)?);
    }
    let mantissa = f64::from(u.int_in_range(-1_000_000i32..=1_000_000)?) / 100_000.0;
    let scale = match u.int_in_range(0u8..=9)? {
        0 => 1e-6,
        1 => 1e-3,
        2..=7 => 1.0,
        8 => 1e3,
        _ => 1e8,
    };
    Ok(mantissa * scale)
}

/// A finite constant, with the same bias.
pub fn constant(u: &mut Unstructured<'_>) -> Result<f64> {
    let v = value(u)?;
    Ok(if v.is_finite() { v } else { 1.0 })
}

/// Prefix terms of one expression over `n_inputs` inputs, at most `max_tokens` long, using every
/// op of the table.
pub fn terms(u: &mut Unstructured<'_>, n_inputs: usize, max_tokens: usize) -> Result<Vec<Term>> {
    let mut out = Vec::new();
    let mut open: usize = 1;
    while open > 0 {
        let room = max_tokens.saturating_sub(out.len());
        // An op of arity a leaves `open - 1 + a` operands to fill with the remaining room - 1.
        let can = |arity: usize| open - 1 + arity < room;
        let kind = u.int_in_range(0u8..=9)?;
        let term = if kind < 3 && can(2) {
            Term::Op(*u.choose(&binary_ops())?)
        } else if kind < 5 && can(1) {
            Term::Op(*u.choose(&unary_ops())?)
        } else if u.ratio(2, 3)? {
            Term::Input(u.int_in_range(0..=(n_inputs - 1) as u8)?)
        } else {
            Term::Const(constant(u)?)
        };
        open = open - 1
            + usize::from(match term {
                Term::Op(op) => op.arity(),
                _ => 0,
            });
        out.push(term);
    }
    Ok(out)
}

fn binary_ops() -> Vec<Op> {
    Op::ALL.iter().copied().filter(|op| op.arity() == 2).collect()
}

fn unary_ops() -> Vec<Op> {
    Op::ALL.iter().copied().filter(|op| op.arity() == 1).collect()
}

/// A whole policy: 1 to 8 inputs, 1 to 3 actions, finite bounds.
pub fn policy(u: &mut Unstructured<'_>) -> Result<PolicyFile> {
    let n_inputs = u.int_in_range(1usize..=8)?;
    let n_actions = u.int_in_range(1usize..=3)?;
    let mut bounds = Vec::new();
    let mut actions = Vec::new();
    for _ in 0..n_actions {
        let (a, b) = (constant(u)?, constant(u)?);
        bounds.push(if a <= b { (a, b) } else { (b, a) });
        let max_tokens = u.int_in_range(1usize..=30)?;
        let terms = terms(u, n_inputs, max_tokens)?;
        actions.push(Expr::new(terms, n_inputs).map_err(|_| arbitrary::Error::IncorrectFormat)?);
    }
    PolicyFile::new(None, n_inputs, bounds, actions).map_err(|_| arbitrary::Error::IncorrectFormat)
}

/// `n` observation values.
pub fn observation(u: &mut Unstructured<'_>, n: usize) -> Result<Vec<f64>> {
    (0..n).map(|_| value(u)).collect()
}

/// A deterministic stream of bytes for `Unstructured` (xorshift64*): the seeded stand-in for a
/// fuzzer's input in the ordinary test suite.
pub fn seeded_bytes(seed: u64, len: usize) -> Vec<u8> {
    let mut x = seed ^ 0x9e37_79b9_7f4a_7c15;
    let mut out = Vec::with_capacity(len + 8);
    while out.len() < len {
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        out.extend_from_slice(&x.wrapping_mul(0x2545_f491_4f6c_dd1d).to_le_bytes());
    }
    out.truncate(len);
    out
}

/// The fixed set of random policies whose generated Rust `build.rs` compiles into the tests.
pub fn fixed_policies(count: usize) -> Vec<PolicyFile> {
    let mut out = Vec::new();
    let mut seed = 0;
    while out.len() < count {
        let bytes = seeded_bytes(seed, 4096);
        seed += 1;
        if let Ok(p) = policy(&mut Unstructured::new(&bytes)) {
            out.push(p);
        }
    }
    out
}
