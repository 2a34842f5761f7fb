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
    let mut machine = Machine { rest: code, top: T::ZERO, sp: 0, scratch, inputs, consts };
    while let [opcode, ..] = machine.rest {
        Op::step(&mut machine, *opcode);
    }
    machine.top
}

/// What the op table's dispatch (`Op::step`) drives: the scalar [`Machine`] and the batched
/// [`LaneMachine`] execute the same ops with the same closures.
pub(crate) trait Executor<T> {
    fn unary(&mut self, f: impl Fn(T) -> T);
    /// `f(first, second)`: the first operand in prefix order is the top of the stack.
    fn binary(&mut self, f: impl Fn(T, T) -> T);
    fn input(&mut self);
    fn constant(&mut self);
    fn skip(&mut self);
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
}

/// The pool constant `lo + 256 hi` of a `T` policy.
#[inline(always)]
fn pool_constant<T: Precision>(consts: &[u8], lo: u8, hi: u8) -> T {
    let start = usize::from(u16::from_le_bytes([lo, hi])) * T::WIDTH;
    consts.get(start..start + T::WIDTH).and_then(T::from_le_slice).unwrap_or(T::ZERO)
}

impl<T: Precision> Executor<T> for Machine<'_, T> {
    #[inline(always)]
    fn input(&mut self) {
        let [_, index, tail @ ..] = self.rest else {
            self.rest = &[];
            return;
        };
        let value = self.inputs.get(usize::from(*index)).copied().unwrap_or(T::ZERO);
        self.rest = tail;
        self.push(value);
    }

    #[inline(always)]
    fn constant(&mut self) {
        let [_, lo, hi, tail @ ..] = self.rest else {
            self.rest = &[];
            return;
        };
        let value = pool_constant(self.consts, *lo, *hi);
        self.rest = tail;
        self.push(value);
    }

    #[inline(always)]
    fn unary(&mut self, f: impl Fn(T) -> T) {
        self.top = f(self.top);
        self.skip();
    }

    #[inline(always)]
    fn binary(&mut self, f: impl Fn(T, T) -> T) {
        self.sp = self.sp.wrapping_sub(1);
        let second = self.scratch.get(self.sp).copied().unwrap_or(T::ZERO);
        self.top = f(self.top, second);
        self.skip();
    }

    #[inline(always)]
    fn skip(&mut self) {
        self.rest = self.rest.get(1..).unwrap_or(&[]);
    }
}

/// The batched interpreter: one program over many observations ("lanes") at once. Each stack
/// slot is a column of `lanes` values, so every op dispatches once and then runs a plain loop
/// over the lanes; each lane computes exactly what the scalar interpreter computes for it.
pub(crate) struct LaneMachine<'m, T> {
    pub(crate) rest: &'m [u8],
    pub(crate) lanes: usize,
    /// Columns in use.
    pub(crate) sp: usize,
    /// `depth` columns of `lanes` values.
    pub(crate) stack: &'m mut [T],
    /// `lanes` observations of `n_inputs` values each, lane after lane.
    pub(crate) inputs: &'m [T],
    pub(crate) n_inputs: usize,
    pub(crate) consts: &'m [u8],
}

impl<T: Precision> LaneMachine<'_, T> {
    /// The column being pushed, advancing the stack.
    #[inline(always)]
    fn push_column(&mut self) -> &mut [T] {
        let start = self.sp.saturating_mul(self.lanes);
        self.sp = self.sp.saturating_add(1);
        let end = start.saturating_add(self.lanes);
        self.stack.get_mut(start..end).unwrap_or(&mut [])
    }

    /// Runs the whole program; the result is in the first column.
    #[inline(always)]
    pub(crate) fn run(&mut self) {
        while let [opcode, ..] = self.rest {
            Op::step(self, *opcode);
        }
    }
}

impl<T: Precision> Executor<T> for LaneMachine<'_, T> {
    #[inline(always)]
    fn input(&mut self) {
        let [_, index, tail @ ..] = self.rest else {
            self.rest = &[];
            return;
        };
        self.rest = tail;
        let index = usize::from(*index);
        let (inputs, n_inputs) = (self.inputs, self.n_inputs.max(1));
        let column = self.push_column();
        for (slot, obs) in column.iter_mut().zip(inputs.chunks_exact(n_inputs)) {
            *slot = obs.get(index).copied().unwrap_or(T::ZERO);
        }
    }

    #[inline(always)]
    fn constant(&mut self) {
        let [_, lo, hi, tail @ ..] = self.rest else {
            self.rest = &[];
            return;
        };
        self.rest = tail;
        let value: T = pool_constant(self.consts, *lo, *hi);
        self.push_column().fill(value);
    }

    #[inline(always)]
    fn unary(&mut self, f: impl Fn(T) -> T) {
        let start = self.sp.saturating_sub(1).saturating_mul(self.lanes);
        if let Some(column) = self.stack.get_mut(start..start.saturating_add(self.lanes)) {
            for x in column {
                *x = f(*x);
            }
        }
        self.skip();
    }

    #[inline(always)]
    fn binary(&mut self, f: impl Fn(T, T) -> T) {
        // The top column holds the first operand, the one below the second; the result
        // replaces the second.
        let top = self.sp.saturating_sub(1).saturating_mul(self.lanes);
        let (below, above) = self.stack.split_at_mut(top.min(self.stack.len()));
        let second_start = top.saturating_sub(self.lanes);
        if let (Some(second), Some(first)) = (below.get_mut(second_start..), above.get(..self.lanes)) {
            for (s, &a) in second.iter_mut().zip(first) {
                *s = f(a, *s);
            }
        }
        self.sp = self.sp.saturating_sub(1);
        self.skip();
    }

    #[inline(always)]
    fn skip(&mut self) {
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
        [OPCODE_CONST, lo, hi, tail @ ..] => Some((Token::Const(u16::from_le_bytes([*lo, *hi])), tail)),
        [OPCODE_INPUT | OPCODE_CONST, ..] => None,
        [opcode, tail @ ..] => Op::from_opcode(*opcode).map(|op| (Token::Op(op), tail)),
        [] => None,
    }
}
