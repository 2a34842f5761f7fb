//! Programs: what a valid one is ([`check_program`] over prefix token lists), the one walk that
//! computes a program's stack depth, and [`Program`], the view of one validated program's code
//! in a decoded policy.
//!
//! In the bytecode a program's tokens are stored in *reverse* prefix order: reading prefix
//! tokens backwards, every operand is evaluated before its operator, so the interpreter is one
//! forward pass over the bytes with a value stack, and no recursion or second buffer is needed.

use core::marker::PhantomData;

use crate::error::{ProgramError, ProgramErrorKind};
use crate::float::Precision;
use crate::interpreter::interpret;
use crate::limits::{MAX_PROGRAM_TOKENS, MAX_STACK_DEPTH};
use crate::token::{Token, TokensReversed};

/// The evaluation stack, followed token by token in the order of evaluation (reverse prefix
/// order). The one computation of stack depth: [`check_program`], the bytecode decoder and
/// [`Program::stack_depth`] all walk a program with it.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct StackDepth {
    depth: usize,
    deepest: usize,
}

impl StackDepth {
    /// Evaluates `token`: pops its operands and pushes its value. Returns the depth after it,
    /// `None` if the stack holds fewer values than the token has operands.
    #[inline]
    pub(crate) fn push(&mut self, token: Token) -> Option<usize> {
        let below = self.depth.checked_sub(usize::from(token.arity()))?;
        self.depth = below.saturating_add(1);
        self.deepest = self.deepest.max(self.depth);
        Some(self.depth)
    }

    /// Values on the stack now.
    pub(crate) fn depth(&self) -> usize {
        self.depth
    }

    /// Values the stack has held at its deepest.
    pub(crate) fn deepest(&self) -> usize {
        self.deepest
    }

    /// The deepest stack evaluating `tokens` (in the order of evaluation) needs; `None` if an
    /// op finds fewer values than it has operands.
    pub(crate) fn of(tokens: impl IntoIterator<Item = Token>) -> Option<usize> {
        let mut stack = StackDepth::default();
        for token in tokens {
            stack.push(token)?;
        }
        Some(stack.deepest())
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
    // The stack depth of the evaluation order (reverse prefix). The forward pass has shown the
    // list to be one complete expression, so the walk cannot run out of operands.
    let stack_depth = StackDepth::of(tokens.iter().rev().copied()).unwrap_or(0);
    if stack_depth > MAX_STACK_DEPTH {
        return Err(at(0, ProgramErrorKind::TooDeep { depth: stack_depth }));
    }
    Ok(ProgramShape { tokens: tokens.len(), code_bytes, stack_depth })
}

/// One validated expression: a view of its code in a decoded [`crate::Policy`].
///
/// A `Program` exists only for code the decoder has validated, so evaluating it has no failure
/// path: every opcode is known, every index in range, and the stack never under- or overflows.
#[derive(Clone, Copy, Debug)]
pub struct Program<'a, T> {
    code: &'a [u8],
    consts: &'a [u8],
    _precision: PhantomData<T>,
}

impl<'a, T: Precision> Program<'a, T> {
    /// The program `code` (validated) of a policy whose constant pool is `consts`.
    pub(crate) fn new(code: &'a [u8], consts: &'a [u8]) -> Self {
        Program { code, consts, _precision: PhantomData }
    }

    /// The values the evaluation stack holds at its deepest: the scratch slots
    /// [`Program::eval`] needs.
    pub fn stack_depth(&self) -> usize {
        // Validated code never runs out of operands.
        StackDepth::of(self.tokens_reversed()).unwrap_or(0)
    }

    /// The number of tokens.
    pub fn len(&self) -> usize {
        self.tokens_reversed().count()
    }

    /// Always false: programs have at least one token.
    pub fn is_empty(&self) -> bool {
        self.code.is_empty()
    }

    /// The bytecode of this program (reverse prefix order).
    pub fn code(&self) -> &'a [u8] {
        self.code
    }

    /// The policy's constant pool, as stored.
    pub(crate) fn consts(&self) -> &'a [u8] {
        self.consts
    }

    /// The tokens in reverse prefix order (the order of evaluation). Collect and reverse them to
    /// get the prefix order.
    pub fn tokens_reversed(&self) -> TokensReversed<'a> {
        TokensReversed::new(self.code)
    }

    /// The expression's value at `inputs`, with plain IEEE-754 arithmetic: no rule for
    /// non-finite values and no clipping (those belong to [`crate::Policy::act`]).
    ///
    /// `scratch` must hold at least [`Program::stack_depth`] values; `inputs` at least as many
    /// as the policy has. Policies check both once per call; a caller that breaks this contract
    /// reads missing values as zero instead of panicking.
    #[inline]
    pub fn eval(&self, inputs: &[T], scratch: &mut [T]) -> T {
        interpret(self.code, self.consts, inputs, scratch)
    }
}
