//! The interpreter: the scalar machine behind [`Program::eval`](crate::Program::eval) and the
//! batched one behind [`Policy::act_lanes`](crate::Policy::act_lanes). Both implement the op
//! table's `Executor`, so every op has one definition, in `op.rs`.

use crate::float::Precision;
use crate::op::{Executor, Op};

/// Evaluates validated `code` over `inputs` with the scalar machine; the value left on the stack.
#[inline(always)]
pub(crate) fn interpret<T: Precision>(code: &[u8], consts: &[u8], inputs: &[T], scratch: &mut [T]) -> T {
    let mut machine = Machine { rest: code, top: T::ZERO, sp: 0, scratch, inputs, consts };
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
struct Machine<'m, T> {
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
    rest: &'m [u8],
    lanes: usize,
    /// Columns in use.
    sp: usize,
    /// `depth` columns of `lanes` values.
    stack: &'m mut [T],
    /// `lanes` observations of `n_inputs` values each, lane after lane.
    inputs: &'m [T],
    n_inputs: usize,
    consts: &'m [u8],
}

impl<'m, T: Precision> LaneMachine<'m, T> {
    /// A machine that runs validated `code` (with the constant pool `consts`) over `lanes`
    /// observations of `n_inputs` values each, lane after lane in `inputs`, with `stack` as its
    /// columns.
    pub(crate) fn new(
        code: &'m [u8],
        consts: &'m [u8],
        lanes: usize,
        stack: &'m mut [T],
        inputs: &'m [T],
        n_inputs: usize,
    ) -> Self {
        LaneMachine { rest: code, lanes, sp: 0, stack, inputs, n_inputs, consts }
    }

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
