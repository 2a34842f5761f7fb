//! A validated program and the interpreter that evaluates it.
//!
//! In the bytecode a program's tokens are stored in *reverse* prefix order: reading prefix
//! tokens backwards, every operand is evaluated before its operator, so the interpreter is one
//! forward pass over the bytes with a value stack, and no recursion or second buffer is needed.

use core::marker::PhantomData;

use crate::op::{OPCODE_CONST, OPCODE_INPUT};
use crate::{Op, Precision, Token};

/// One validated expression: a view of its code in a decoded [`crate::Policy`].
///
/// A `Program` exists only for code the decoder has validated, so evaluating it has no failure
/// path: every opcode is known, every index in range, and the stack never under- or overflows.
#[derive(Clone, Copy, Debug)]
pub struct Program<'a, T> {
    pub(crate) code: &'a [u8],
    pub(crate) consts: &'a [u8],
    pub(crate) _precision: PhantomData<T>,
}

impl<'a, T: Precision> Program<'a, T> {
    /// The values the evaluation stack holds at its deepest: the scratch slots
    /// [`Program::eval`] needs.
    pub fn stack_depth(&self) -> usize {
        let mut depth: usize = 0;
        let mut deepest: usize = 0;
        for token in self.tokens_reversed() {
            depth = (depth + 1).saturating_sub(usize::from(token.arity()));
            deepest = deepest.max(depth);
        }
        deepest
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

    /// The tokens in reverse prefix order (the order of evaluation). Collect and reverse them to
    /// get the prefix order.
    pub fn tokens_reversed(&self) -> TokensReversed<'a> {
        TokensReversed { code: self.code }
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

/// The interpreter.
#[inline(always)]
fn interpret<T: Precision>(code: &[u8], consts: &[u8], inputs: &[T], scratch: &mut [T]) -> T {
    let mut machine = Machine {
        rest: code,
        top: T::ZERO,
        sp: 0,
        scratch,
        inputs,
        consts,
    };
    while let [opcode, ..] = machine.rest {
        Op::step(&mut machine, *opcode);
    }
    machine.top
}

/// The interpreter's state. `rest` is the code not yet executed, its first byte the current
/// opcode. `top` caches the top of the stack in a register; `scratch[..sp]` holds the values
/// below it (the first push parks a dummy in slot 0, so depth `d` uses `d` slots).
///
/// Validation makes every fallback below unreachable; they exist so that no input, however it
/// was produced, can make evaluation panic. The code is consumed by slice patterns, so there is
/// no program counter to overflow or index with.
pub(crate) struct Machine<'m, T> {
    rest: &'m [u8],
    top: T,
    sp: usize,
    scratch: &'m mut [T],
    inputs: &'m [T],
    consts: &'m [u8],
}

impl<T: Precision> Machine<'_, T> {
    #[inline(always)]
    fn push(&mut self, value: T) {
        if let Some(slot) = self.scratch.get_mut(self.sp) {
            *slot = self.top;
        }
        self.sp = self.sp.wrapping_add(1);
        self.top = value;
    }

    #[inline(always)]
    pub(crate) fn input(&mut self) {
        let [_, index, tail @ ..] = self.rest else {
            self.rest = &[];
            return;
        };
        let value = self
            .inputs
            .get(usize::from(*index))
            .copied()
            .unwrap_or(T::ZERO);
        self.rest = tail;
        self.push(value);
    }

    #[inline(always)]
    pub(crate) fn constant(&mut self) {
        let [_, lo, hi, tail @ ..] = self.rest else {
            self.rest = &[];
            return;
        };
        let start = usize::from(u16::from_le_bytes([*lo, *hi])) * T::WIDTH;
        let value = self
            .consts
            .get(start..start + T::WIDTH)
            .and_then(T::from_le_slice)
            .unwrap_or(T::ZERO);
        self.rest = tail;
        self.push(value);
    }

    #[inline(always)]
    pub(crate) fn unary(&mut self, f: impl FnOnce(T) -> T) {
        self.top = f(self.top);
        self.skip();
    }

    /// `f(first, second)`: the first operand in prefix order is the top of the stack.
    #[inline(always)]
    pub(crate) fn binary(&mut self, f: impl FnOnce(T, T) -> T) {
        self.sp = self.sp.wrapping_sub(1);
        let second = self.scratch.get(self.sp).copied().unwrap_or(T::ZERO);
        self.top = f(self.top, second);
        self.skip();
    }

    #[inline(always)]
    pub(crate) fn skip(&mut self) {
        self.rest = self.rest.get(1..).unwrap_or(&[]);
    }
}

/// Iterator over a program's tokens in reverse prefix order; see [`Program::tokens_reversed`].
#[derive(Clone, Debug)]
pub struct TokensReversed<'a> {
    code: &'a [u8],
}

impl Iterator for TokensReversed<'_> {
    type Item = Token;

    fn next(&mut self) -> Option<Token> {
        let (token, tail) = decode_token(self.code)?;
        self.code = tail;
        Some(token)
    }
}

/// Reads the token at the start of `code`, if it is a complete, known token.
pub(crate) fn decode_token(code: &[u8]) -> Option<(Token, &[u8])> {
    match code {
        [OPCODE_INPUT, index, tail @ ..] => Some((Token::Input(*index), tail)),
        [OPCODE_CONST, lo, hi, tail @ ..] => {
            Some((Token::Const(u16::from_le_bytes([*lo, *hi])), tail))
        }
        [OPCODE_INPUT | OPCODE_CONST, ..] => None,
        [opcode, tail @ ..] => Op::from_opcode(*opcode).map(|op| (Token::Op(op), tail)),
        [] => None,
    }
}
