//! Policies: one validated program per action dimension plus the action bounds, evaluated
//! straight from their bytecode (which can stay in flash).
//!
//! [`Policy::decode`] hands the bytes to the container's decoder (`bytecode.rs`, which also
//! holds the encoder, [`crate::PolicyParts::encode`]) and keeps the zero-copy view it returns;
//! everything here reads that view. The action rule, [`finish_action`], is defined here.

use core::marker::PhantomData;

use crate::bytecode::{self, Programs, Sections};
use crate::error::{DecodeError, SizeError};
use crate::float::{Float, Precision};
use crate::interpreter::LaneMachine;
use crate::program::Program;

/// The action rule of the language, applied to each output of a program: a value that is NaN or
/// infinite becomes `+0.0`, then the value is clipped to `[low, high]`.
///
/// Public so that every backend applies the same rule (see `docs/semantics.md`).
#[inline(always)]
pub fn finish_action<T: Float>(raw: T, low: T, high: T) -> T {
    let finite = if raw.is_finite() { raw } else { T::ZERO };
    if finite < low {
        low
    } else if finite > high {
        high
    } else {
        finite
    }
}

/// A validated policy: a zero-copy view of its bytecode.
///
/// ```
/// use dsp_runtime::{Op, Policy, PolicyParts, Token};
/// // a = 10*s3 + s4, clipped to [-1, 1]
/// let program = [Token::Op(Op::Add), Token::Op(Op::Mul), Token::Const(0), Token::Input(2), Token::Input(3)];
/// let parts = PolicyParts { n_inputs: 4, bounds: &[(-1.0f32, 1.0)], consts: &[10.0], programs: &[&program] };
/// let mut buffer = [0u8; 64];
/// let bytes = parts.encode(&mut buffer).unwrap(); // the 43 bytes written
///
/// let policy = Policy::<f32>::decode(bytes).unwrap();
/// let evaluator = policy.evaluator::<4, 1, 3>().unwrap(); // sizes checked once
/// assert_eq!(evaluator.act(&[0.0, 0.0, 0.01, 0.02]), [10.0 * 0.01 + 0.02]); // f32 arithmetic
/// assert_eq!(evaluator.act(&[0.0, 0.0, f32::NAN, 0.0]), [0.0]); // NaN becomes 0
/// assert_eq!(evaluator.act(&[0.0, 0.0, 5.0, 0.0]), [1.0]); // clipped
/// ```
#[derive(Clone, Copy, Debug)]
pub struct Policy<'a, T> {
    sections: Sections<'a>,
    _precision: PhantomData<T>,
}

impl<'a, T: Precision> Policy<'a, T> {
    /// Validates `bytes` completely and returns the policy. Never panics, whatever the bytes.
    pub fn decode(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        let sections = bytecode::decode::<T>(bytes)?;
        Ok(Policy { sections, _precision: PhantomData })
    }

    /// Number of inputs (observation size).
    pub fn n_inputs(&self) -> usize {
        self.sections.n_inputs
    }

    /// Number of outputs (action size): one program each.
    pub fn n_outputs(&self) -> usize {
        self.sections.n_outputs
    }

    /// Size of the constant pool.
    pub fn n_consts(&self) -> usize {
        self.sections.n_consts
    }

    /// The deepest evaluation stack of any program: the scratch slots an evaluation needs.
    pub fn stack_depth(&self) -> usize {
        self.sections.stack_depth
    }

    /// The RAM one evaluation needs beyond the observation and action buffers, in bytes: the
    /// scratch stack of [`Policy::stack_depth`] values. The bytecode itself is read in place.
    pub fn eval_ram_bytes(&self) -> usize {
        self.sections.stack_depth * core::mem::size_of::<T>()
    }

    /// The stored CRC-32.
    pub fn checksum(&self) -> u32 {
        self.sections.checksum
    }

    /// The bytecode's length in bytes.
    pub fn encoded_len(&self) -> usize {
        self.sections.len
    }

    /// The bounds of output `output`.
    pub fn bounds(&self, output: usize) -> Option<(T, T)> {
        self.sections.bound(output)
    }

    /// Pool constant `index`.
    pub fn constant(&self, index: usize) -> Option<T> {
        self.sections.constant(index)
    }

    /// The programs, one per output.
    pub fn programs(&self) -> Programs<'a, T> {
        self.sections.programs()
    }

    /// The program of output `output`.
    pub fn program(&self, output: usize) -> Option<Program<'a, T>> {
        self.programs().nth(output)
    }

    /// Computes the actions for `obs`: each program's value, made finite and clipped
    /// ([`finish_action`]). `scratch` needs [`Policy::stack_depth`] slots.
    pub fn act(&self, obs: &[T], actions: &mut [T], scratch: &mut [T]) -> Result<(), SizeError> {
        self.check_sizes(obs.len(), actions.len(), scratch.len())?;
        self.act_unchecked_sizes(obs, actions, scratch);
        Ok(())
    }

    /// Computes the actions for `lanes` observations at once, each bit-identical to [`act`]
    /// on that observation alone, with every op dispatched once per batch.
    ///
    /// `obs` holds `lanes * n_inputs` values (one observation after another), `actions` gets
    /// `lanes * n_outputs`, and `scratch` needs [`Policy::stack_depth`]` * lanes` slots.
    ///
    /// [`act`]: Policy::act
    pub fn act_lanes(&self, lanes: usize, obs: &[T], actions: &mut [T], scratch: &mut [T]) -> Result<(), SizeError> {
        let (n_inputs, n_outputs, stack_depth) = (self.n_inputs(), self.n_outputs(), self.stack_depth());
        let need = |per_lane: usize| per_lane.saturating_mul(lanes);
        if obs.len() != need(n_inputs) {
            return Err(SizeError::Inputs { expected: need(n_inputs), got: obs.len() });
        }
        if actions.len() != need(n_outputs) {
            return Err(SizeError::Outputs { expected: need(n_outputs), got: actions.len() });
        }
        if scratch.len() < need(stack_depth) {
            return Err(SizeError::Scratch { needed: need(stack_depth), got: scratch.len() });
        }
        for (k, (program, (low, high))) in self.programs().zip(self.sections.bounds::<T>()).enumerate() {
            let mut machine = LaneMachine::new(program.code(), program.consts(), lanes, &mut *scratch, obs, n_inputs);
            machine.run();
            let values = scratch.get(..lanes).unwrap_or(&[]);
            for (lane_actions, &value) in actions.chunks_exact_mut(n_outputs.max(1)).zip(values) {
                if let Some(slot) = lane_actions.get_mut(k) {
                    *slot = finish_action(value, low, high);
                }
            }
        }
        Ok(())
    }

    /// A fixed-size evaluator: the sizes are checked here, once, so its `act` cannot fail.
    pub fn evaluator<const INPUTS: usize, const OUTPUTS: usize, const STACK: usize>(
        &self,
    ) -> Result<Evaluator<'a, T, INPUTS, OUTPUTS, STACK>, SizeError> {
        self.check_sizes(INPUTS, OUTPUTS, STACK)?;
        Ok(Evaluator { policy: *self })
    }

    fn check_sizes(&self, inputs: usize, outputs: usize, scratch: usize) -> Result<(), SizeError> {
        if inputs != self.n_inputs() {
            return Err(SizeError::Inputs { expected: self.n_inputs(), got: inputs });
        }
        if outputs != self.n_outputs() {
            return Err(SizeError::Outputs { expected: self.n_outputs(), got: outputs });
        }
        if scratch < self.stack_depth() {
            return Err(SizeError::Scratch { needed: self.stack_depth(), got: scratch });
        }
        Ok(())
    }

    #[inline]
    fn act_unchecked_sizes(&self, obs: &[T], actions: &mut [T], scratch: &mut [T]) {
        for ((slot, program), (low, high)) in actions.iter_mut().zip(self.programs()).zip(self.sections.bounds::<T>()) {
            *slot = finish_action(program.eval(obs, scratch), low, high);
        }
    }
}

/// Evaluates a policy with sizes fixed at compile time; see [`Policy::evaluator`].
/// The scratch stack lives on the caller's stack: `STACK * size_of::<T>()` bytes.
#[derive(Clone, Copy, Debug)]
pub struct Evaluator<'a, T, const INPUTS: usize, const OUTPUTS: usize, const STACK: usize> {
    policy: Policy<'a, T>,
}

impl<'a, T: Precision, const INPUTS: usize, const OUTPUTS: usize, const STACK: usize>
    Evaluator<'a, T, INPUTS, OUTPUTS, STACK>
{
    /// The actions for `obs`.
    #[inline]
    pub fn act(&self, obs: &[T; INPUTS]) -> [T; OUTPUTS] {
        let mut scratch = [T::ZERO; STACK];
        let mut actions = [T::ZERO; OUTPUTS];
        self.policy.act_unchecked_sizes(obs, &mut actions, &mut scratch);
        actions
    }

    /// The policy this evaluator runs.
    pub fn policy(&self) -> &Policy<'a, T> {
        &self.policy
    }
}
