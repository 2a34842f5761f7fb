//! Tokens: the words a program is written in, and the check that a token list is one expression.

use crate::op::{OPCODE_CONST, OPCODE_INPUT};
use crate::{Op, ProgramError, ProgramErrorKind};

/// The most tokens one program may have.
pub const MAX_PROGRAM_TOKENS: usize = 4096;
/// The deepest evaluation stack one program may need.
pub const MAX_STACK_DEPTH: usize = 1024;

/// One token of a program in prefix (pre-order) notation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Token {
    /// An operator; its operands follow it.
    Op(Op),
    /// An input, 0-based: `Input(0)` is written `s1`.
    Input(u8),
    /// A constant: an index into the policy's constant pool.
    Const(u16),
}

impl Token {
    /// The number of operands the token takes (0 for inputs and constants).
    pub const fn arity(self) -> u8 {
        match self {
            Token::Op(op) => op.arity(),
            Token::Input(_) | Token::Const(_) => 0,
        }
    }

    /// Bytes the token takes in the bytecode.
    pub const fn encoded_len(self) -> usize {
        match self {
            Token::Op(_) => 1,
            Token::Input(_) => 2,
            Token::Const(_) => 3,
        }
    }

    /// Writes the token's bytecode; returns the bytes written, `None` if `out` is too short.
    pub(crate) fn encode(self, out: &mut [u8]) -> Option<usize> {
        match self {
            Token::Op(op) => {
                *out.first_mut()? = op.opcode();
                Some(1)
            }
            Token::Input(index) => {
                let [code, i, ..] = out else { return None };
                *code = OPCODE_INPUT;
                *i = index;
                Some(2)
            }
            Token::Const(index) => {
                let [code, lo, hi, ..] = out else {
                    return None;
                };
                let [l, h] = index.to_le_bytes();
                *code = OPCODE_CONST;
                *lo = l;
                *hi = h;
                Some(3)
            }
        }
    }
}

impl core::fmt::Display for Token {
    /// Prefix-list spelling: `add`, `s3`, `c0` (constants by pool index).
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Token::Op(op) => f.write_str(op.name()),
            Token::Input(i) => write!(f, "s{}", u16::from(*i) + 1),
            Token::Const(i) => write!(f, "c{i}"),
        }
    }
}

/// What a valid program is like; computed by [`check_program`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProgramShape {
    /// Number of tokens.
    pub tokens: usize,
    /// Bytes of bytecode.
    pub code_bytes: usize,
    /// Values the evaluation stack holds at its deepest.
    pub stack_depth: usize,
}

/// Checks that `tokens`, in prefix order, are exactly one expression over `n_inputs` inputs and
/// `n_consts` pool constants, within the language's limits.
///
/// ```
/// use dsp_runtime::{check_program, Op, Token};
/// // 10*s3 + s4, with 10 at pool index 0
/// let t = [Token::Op(Op::Add), Token::Op(Op::Mul), Token::Const(0), Token::Input(2), Token::Input(3)];
/// let shape = check_program(&t, 4, 1).unwrap();
/// assert_eq!(shape.stack_depth, 3);
/// ```
pub fn check_program(tokens: &[Token], n_inputs: usize, n_consts: usize) -> Result<ProgramShape, ProgramError> {
    let at = |position: usize, kind| ProgramError { position, kind };
    if tokens.is_empty() {
        return Err(at(0, ProgramErrorKind::Empty));
    }
    if tokens.len() > MAX_PROGRAM_TOKENS {
        return Err(at(MAX_PROGRAM_TOKENS, ProgramErrorKind::TooLong));
    }
    // Forward pass in prefix order: operand accounting and references.
    let mut open: usize = 1;
    let mut code_bytes: usize = 0;
    for (position, &token) in tokens.iter().enumerate() {
        if open == 0 {
            return Err(at(position, ProgramErrorKind::TrailingTokens));
        }
        match token {
            Token::Input(i) if usize::from(i) >= n_inputs => {
                return Err(at(position, ProgramErrorKind::InputOutOfRange { index: i.into() }));
            }
            Token::Const(i) if usize::from(i) >= n_consts => {
                return Err(at(position, ProgramErrorKind::ConstOutOfRange { index: i.into() }));
            }
            _ => {}
        }
        open = open - 1 + usize::from(token.arity());
        code_bytes += token.encoded_len();
    }
    if open != 0 {
        return Err(at(tokens.len(), ProgramErrorKind::Incomplete { missing: open }));
    }
    // Backward pass: the stack depth of the evaluation order (reverse prefix).
    let mut depth: usize = 0;
    let mut stack_depth: usize = 0;
    for &token in tokens.iter().rev() {
        depth = depth + 1 - usize::from(token.arity());
        stack_depth = stack_depth.max(depth);
    }
    if stack_depth > MAX_STACK_DEPTH {
        return Err(at(0, ProgramErrorKind::TooDeep { depth: stack_depth }));
    }
    Ok(ProgramShape { tokens: tokens.len(), code_bytes, stack_depth })
}
