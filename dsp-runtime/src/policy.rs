//! Policies: one program per action dimension plus the action bounds, stored as bytecode.
//!
//! [`PolicyParts::encode`] writes the bytecode, [`Policy::decode`] validates it once and gives a
//! zero-copy view that evaluates straight from the bytes (which can stay in flash).
//! The format is specified byte by byte in `docs/bytecode.md`.

use core::marker::PhantomData;

use crate::error::{DecodeError, DecodeErrorKind, EncodeError, SizeError};
use crate::op::{OPCODE_CONST, OPCODE_INPUT};
use crate::program::{LaneMachine, Program, decode_token};
use crate::token::{MAX_PROGRAM_TOKENS, MAX_STACK_DEPTH, check_program};
use crate::{Float, Precision, Token, crc32};

/// The first four bytes of every policy.
pub const MAGIC: [u8; 4] = *b"DSPB";
/// The format version this crate reads and writes.
pub const FORMAT_VERSION: u8 = 1;
/// Bytes before the first action bound.
pub const HEADER_LEN: usize = 16;
/// Bytes of the trailing CRC-32.
pub const CHECKSUM_LEN: usize = 4;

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

/// The parts of a policy, for encoding. Programs are prefix token lists.
#[derive(Clone, Copy, Debug)]
pub struct PolicyParts<'a, T> {
    /// Observation size: inputs `s1..s{n_inputs}`.
    pub n_inputs: usize,
    /// `(low, high)` for each output.
    pub bounds: &'a [(T, T)],
    /// The constant pool that `Token::Const` indexes.
    pub consts: &'a [T],
    /// One program per output, in prefix order.
    pub programs: &'a [&'a [Token]],
}

impl<T: Precision> PolicyParts<'_, T> {
    /// Validates everything and returns the exact encoded size in bytes.
    pub fn encoded_len(&self) -> Result<usize, EncodeError> {
        Ok(self.check()?.0)
    }

    /// Validates, then writes the bytecode into `out`; returns the number of bytes written.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, EncodeError> {
        let (len, stack_depth) = self.check()?;
        let out = out.get_mut(..len).ok_or(EncodeError::BufferTooSmall { needed: len })?;
        // After `check`, every write below fits: the fallbacks report the only way they could fail.
        let short = EncodeError::BufferTooSmall { needed: len };
        let mut w = Writer { out, at: 0 };
        w.bytes(&MAGIC).ok_or(short)?;
        w.bytes(&[FORMAT_VERSION, T::WIDTH as u8, self.n_inputs as u8, self.programs.len() as u8]).ok_or(short)?;
        w.bytes(&(self.consts.len() as u16).to_le_bytes()).ok_or(short)?;
        w.bytes(&(stack_depth as u16).to_le_bytes()).ok_or(short)?;
        w.bytes(&(len as u32).to_le_bytes()).ok_or(short)?;
        for &(low, high) in self.bounds {
            w.value(low).ok_or(short)?;
            w.value(high).ok_or(short)?;
        }
        for &c in self.consts {
            w.value(c).ok_or(short)?;
        }
        for program in self.programs {
            let code_len: usize = program.iter().map(|t| t.encoded_len()).sum();
            w.bytes(&(code_len as u16).to_le_bytes()).ok_or(short)?;
            for token in program.iter().rev() {
                let n = token.encode(w.out.get_mut(w.at..).ok_or(short)?).ok_or(short)?;
                w.at += n;
            }
        }
        let body = w.out.get(..w.at).ok_or(short)?;
        let crc = crc32(body);
        w.bytes(&crc.to_le_bytes()).ok_or(short)?;
        Ok(len)
    }

    /// Validates the parts; returns (encoded length, maximum stack depth).
    fn check(&self) -> Result<(usize, usize), EncodeError> {
        let outputs = self.programs.len();
        if outputs == 0 || outputs > 255 {
            return Err(EncodeError::OutputCount { outputs });
        }
        if self.n_inputs > 255 {
            return Err(EncodeError::InputCount { inputs: self.n_inputs });
        }
        if self.bounds.len() != outputs {
            return Err(EncodeError::BoundsCount { bounds: self.bounds.len(), outputs });
        }
        for (output, &(low, high)) in self.bounds.iter().enumerate() {
            if !bounds_ok(low, high) {
                return Err(EncodeError::BadBounds { output });
            }
        }
        if self.consts.len() > usize::from(u16::MAX) {
            return Err(EncodeError::ConstCount { consts: self.consts.len() });
        }
        if let Some(index) = self.consts.iter().position(|c| !c.is_finite()) {
            return Err(EncodeError::NonFiniteConst { index });
        }
        let mut len = HEADER_LEN + (2 * outputs + self.consts.len()) * T::WIDTH + CHECKSUM_LEN;
        let mut stack_depth = 0;
        for (output, program) in self.programs.iter().enumerate() {
            let shape = check_program(program, self.n_inputs, self.consts.len())
                .map_err(|error| EncodeError::Program { output, error })?;
            if shape.code_bytes > usize::from(u16::MAX) {
                return Err(EncodeError::ProgramTooBig { output });
            }
            len += 2 + shape.code_bytes;
            stack_depth = stack_depth.max(shape.stack_depth);
        }
        Ok((len, stack_depth))
    }
}

fn bounds_ok<T: Float>(low: T, high: T) -> bool {
    low.is_finite() && high.is_finite() && low <= high
}

struct Writer<'o> {
    out: &'o mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, bytes: &[u8]) -> Option<()> {
        let end = self.at.checked_add(bytes.len())?;
        self.out.get_mut(self.at..end)?.copy_from_slice(bytes);
        self.at = end;
        Some(())
    }

    fn value<T: Precision>(&mut self, value: T) -> Option<()> {
        let end = self.at.checked_add(T::WIDTH)?;
        value.write_le(self.out.get_mut(self.at..end)?)?;
        self.at = end;
        Some(())
    }
}

/// A validated policy: a zero-copy view of its bytecode.
///
/// ```
/// use dsp_runtime::{Op, Policy, PolicyParts, Token};
/// // a = 10*s3 + s4, clipped to [-1, 1]
/// let program = [Token::Op(Op::Add), Token::Op(Op::Mul), Token::Const(0), Token::Input(2), Token::Input(3)];
/// let parts = PolicyParts { n_inputs: 4, bounds: &[(-1.0f32, 1.0)], consts: &[10.0], programs: &[&program] };
/// let mut bytes = [0u8; 64];
/// let len = parts.encode(&mut bytes).unwrap();
///
/// let policy = Policy::<f32>::decode(&bytes[..len]).unwrap();
/// let evaluator = policy.evaluator::<4, 1, 3>().unwrap(); // sizes checked once
/// assert_eq!(evaluator.act(&[0.0, 0.0, 0.01, 0.02]), [10.0 * 0.01 + 0.02]); // f32 arithmetic
/// assert_eq!(evaluator.act(&[0.0, 0.0, f32::NAN, 0.0]), [0.0]); // NaN becomes 0
/// assert_eq!(evaluator.act(&[0.0, 0.0, 5.0, 0.0]), [1.0]); // clipped
/// ```
#[derive(Clone, Copy, Debug)]
pub struct Policy<'a, T> {
    n_inputs: usize,
    n_outputs: usize,
    n_consts: usize,
    stack_depth: usize,
    bounds: &'a [u8],
    consts: &'a [u8],
    programs: &'a [u8],
    checksum: u32,
    len: usize,
    _precision: PhantomData<T>,
}

fn err(offset: usize, kind: DecodeErrorKind) -> DecodeError {
    DecodeError { offset, kind }
}

fn read_u16(bytes: &[u8], at: usize) -> Option<u16> {
    let b = bytes.get(at..at.checked_add(2)?)?;
    Some(u16::from_le_bytes(b.try_into().ok()?))
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes(b.try_into().ok()?))
}

impl<'a, T: Precision> Policy<'a, T> {
    /// Validates `bytes` completely and returns the policy. Never panics, whatever the bytes.
    pub fn decode(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        use DecodeErrorKind as K;
        let min_len = HEADER_LEN + CHECKSUM_LEN;
        if bytes.len() < min_len {
            if bytes.len() >= 4 && bytes.get(..4) != Some(&MAGIC[..]) {
                return Err(err(0, K::BadMagic));
            }
            return Err(err(bytes.len(), K::Truncated { needed: min_len }));
        }
        if bytes.get(..4) != Some(&MAGIC[..]) {
            return Err(err(0, K::BadMagic));
        }
        let header = bytes.get(..HEADER_LEN).ok_or(err(0, K::BadMagic))?;
        let [_, _, _, _, version, width, n_inputs, n_outputs, ..] = *header else {
            return Err(err(0, K::BadMagic));
        };
        if version != FORMAT_VERSION {
            return Err(err(4, K::UnsupportedVersion { version }));
        }
        let declared = read_u32(header, 12).ok_or(err(12, K::BadCount))? as usize;
        if declared < min_len {
            return Err(err(12, K::BadCount));
        }
        if bytes.len() < declared {
            return Err(err(bytes.len(), K::Truncated { needed: declared }));
        }
        if bytes.len() > declared {
            return Err(err(declared, K::TrailingBytes { declared }));
        }
        let body_len = declared - CHECKSUM_LEN;
        let body = bytes.get(..body_len).ok_or(err(body_len, K::BadCount))?;
        let stored = read_u32(bytes, body_len).ok_or(err(body_len, K::BadCount))?;
        let computed = crc32(body);
        if stored != computed {
            return Err(err(body_len, K::BadChecksum { stored, computed }));
        }
        if width != 4 && width != 8 {
            return Err(err(5, K::UnknownPrecision { width }));
        }
        if usize::from(width) != T::WIDTH {
            return Err(err(5, K::PrecisionMismatch { stored: width, requested: T::WIDTH as u8 }));
        }
        let n_inputs = usize::from(n_inputs);
        let n_outputs = usize::from(n_outputs);
        if n_outputs == 0 {
            return Err(err(7, K::BadCount));
        }
        let n_consts = usize::from(read_u16(header, 8).ok_or(err(8, K::BadCount))?);
        let declared_depth = usize::from(read_u16(header, 10).ok_or(err(10, K::BadCount))?);

        // Sections.
        let bounds_at = HEADER_LEN;
        let consts_at = bounds_at + 2 * n_outputs * T::WIDTH;
        let programs_at = consts_at + n_consts * T::WIDTH;
        if programs_at > body_len {
            return Err(err(body_len, K::Truncated { needed: programs_at + CHECKSUM_LEN }));
        }
        let section = |from: usize, to: usize| body.get(from..to).ok_or(err(from, K::BadCount));
        let bounds = section(bounds_at, consts_at)?;
        let consts = section(consts_at, programs_at)?;
        let programs = section(programs_at, body_len)?;

        for (output, pair) in bounds.chunks_exact(2 * T::WIDTH).enumerate() {
            let at = bounds_at + output * 2 * T::WIDTH;
            let (lo, hi) = pair.split_at(T::WIDTH);
            let low = T::from_le_slice(lo).ok_or(err(at, K::BadBounds { output }))?;
            let high = T::from_le_slice(hi).ok_or(err(at, K::BadBounds { output }))?;
            if !bounds_ok(low, high) {
                return Err(err(at, K::BadBounds { output }));
            }
        }
        for (index, c) in consts.chunks_exact(T::WIDTH).enumerate() {
            let at = consts_at + index * T::WIDTH;
            let value = T::from_le_slice(c).ok_or(err(at, K::NonFiniteConst { index }))?;
            if !value.is_finite() {
                return Err(err(at, K::NonFiniteConst { index }));
            }
        }

        let mut at = programs_at;
        let mut rest = programs;
        let mut actual_depth = 0;
        for _ in 0..n_outputs {
            // `at` stays below the input's length, so saturation never bites.
            let len = usize::from(
                read_u16(rest, 0).ok_or(err(at, K::Truncated { needed: at.saturating_add(2 + CHECKSUM_LEN) }))?,
            );
            let code_at = at.saturating_add(2);
            let code = rest
                .get(2..2 + len)
                .ok_or(err(code_at, K::Truncated { needed: code_at.saturating_add(len + CHECKSUM_LEN) }))?;
            let depth = validate_code(code, code_at, n_inputs, n_consts, declared_depth)?;
            actual_depth = actual_depth.max(depth);
            rest = rest.get(2 + len..).unwrap_or(&[]);
            at = code_at.saturating_add(len);
        }
        if !rest.is_empty() {
            return Err(err(at, K::TrailingBytes { declared: at }));
        }
        if actual_depth != declared_depth {
            return Err(err(10, K::DepthMismatch { declared: declared_depth, actual: actual_depth }));
        }
        Ok(Policy {
            n_inputs,
            n_outputs,
            n_consts,
            stack_depth: declared_depth,
            bounds,
            consts,
            programs,
            checksum: stored,
            len: declared,
            _precision: PhantomData,
        })
    }

    /// Number of inputs (observation size).
    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }

    /// Number of outputs (action size): one program each.
    pub fn n_outputs(&self) -> usize {
        self.n_outputs
    }

    /// Size of the constant pool.
    pub fn n_consts(&self) -> usize {
        self.n_consts
    }

    /// The deepest evaluation stack of any program: the scratch slots an evaluation needs.
    pub fn stack_depth(&self) -> usize {
        self.stack_depth
    }

    /// The RAM one evaluation needs beyond the observation and action buffers, in bytes: the
    /// scratch stack of [`Policy::stack_depth`] values. The bytecode itself is read in place.
    pub fn eval_ram_bytes(&self) -> usize {
        self.stack_depth * core::mem::size_of::<T>()
    }

    /// The stored CRC-32.
    pub fn checksum(&self) -> u32 {
        self.checksum
    }

    /// The bytecode's length in bytes.
    pub fn encoded_len(&self) -> usize {
        self.len
    }

    /// The bounds of output `output`.
    pub fn bounds(&self, output: usize) -> Option<(T, T)> {
        let w = T::WIDTH;
        let pair = self.bounds.get(output * 2 * w..(output + 1) * 2 * w)?;
        let (lo, hi) = pair.split_at(w);
        Some((T::from_le_slice(lo)?, T::from_le_slice(hi)?))
    }

    /// Pool constant `index`.
    pub fn constant(&self, index: usize) -> Option<T> {
        let w = T::WIDTH;
        T::from_le_slice(self.consts.get(index * w..(index + 1) * w)?)
    }

    /// The programs, one per output.
    pub fn programs(&self) -> Programs<'a, T> {
        Programs { rest: self.programs, consts: self.consts, _precision: PhantomData }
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
        let need = |per_lane: usize| per_lane.saturating_mul(lanes);
        if obs.len() != need(self.n_inputs) {
            return Err(SizeError::Inputs { expected: need(self.n_inputs), got: obs.len() });
        }
        if actions.len() != need(self.n_outputs) {
            return Err(SizeError::Outputs { expected: need(self.n_outputs), got: actions.len() });
        }
        if scratch.len() < need(self.stack_depth) {
            return Err(SizeError::Scratch { needed: need(self.stack_depth), got: scratch.len() });
        }
        let bounds = self.bounds.chunks_exact(2 * T::WIDTH);
        for (k, (program, pair)) in self.programs().zip(bounds).enumerate() {
            let (lo, hi) = pair.split_at(T::WIDTH);
            let low = T::from_le_slice(lo).unwrap_or(T::ZERO);
            let high = T::from_le_slice(hi).unwrap_or(T::ZERO);
            let mut machine = LaneMachine {
                rest: program.code,
                lanes,
                sp: 0,
                stack: &mut *scratch,
                inputs: obs,
                n_inputs: self.n_inputs,
                consts: self.consts,
            };
            machine.run();
            let values = scratch.get(..lanes).unwrap_or(&[]);
            for (lane_actions, &value) in actions.chunks_exact_mut(self.n_outputs.max(1)).zip(values) {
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
        if inputs != self.n_inputs {
            return Err(SizeError::Inputs { expected: self.n_inputs, got: inputs });
        }
        if outputs != self.n_outputs {
            return Err(SizeError::Outputs { expected: self.n_outputs, got: outputs });
        }
        if scratch < self.stack_depth {
            return Err(SizeError::Scratch { needed: self.stack_depth, got: scratch });
        }
        Ok(())
    }

    #[inline]
    fn act_unchecked_sizes(&self, obs: &[T], actions: &mut [T], scratch: &mut [T]) {
        let bounds = self.bounds.chunks_exact(2 * T::WIDTH);
        for ((slot, program), pair) in actions.iter_mut().zip(self.programs()).zip(bounds) {
            let (lo, hi) = pair.split_at(T::WIDTH);
            let low = T::from_le_slice(lo).unwrap_or(T::ZERO);
            let high = T::from_le_slice(hi).unwrap_or(T::ZERO);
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

/// Iterator over a policy's programs; see [`Policy::programs`].
#[derive(Clone, Debug)]
pub struct Programs<'a, T> {
    rest: &'a [u8],
    consts: &'a [u8],
    _precision: PhantomData<T>,
}

impl<'a, T: Precision> Iterator for Programs<'a, T> {
    type Item = Program<'a, T>;

    #[inline]
    fn next(&mut self) -> Option<Program<'a, T>> {
        let [lo, hi, tail @ ..] = self.rest else {
            return None;
        };
        let len = usize::from(u16::from_le_bytes([*lo, *hi]));
        let (code, rest) = tail.split_at_checked(len)?;
        self.rest = rest;
        Some(Program { code, consts: self.consts, _precision: PhantomData })
    }
}

/// Validates one program's code; `base` is its offset in the bytecode, for errors.
/// Returns the program's stack depth.
fn validate_code(
    code: &[u8],
    base: usize,
    n_inputs: usize,
    n_consts: usize,
    declared_depth: usize,
) -> Result<usize, DecodeError> {
    use DecodeErrorKind as K;
    if code.is_empty() {
        return Err(err(base, K::EmptyProgram));
    }
    let mut rest = code;
    let mut depth: usize = 0;
    let mut deepest: usize = 0;
    let mut tokens: usize = 0;
    while !rest.is_empty() {
        // Offsets are bounded by the input's length, so saturation never bites.
        let at = base.saturating_add(code.len().saturating_sub(rest.len()));
        let Some((token, tail)) = decode_token(rest) else {
            return Err(match rest {
                [OPCODE_INPUT | OPCODE_CONST, ..] => {
                    err(at, K::Truncated { needed: base.saturating_add(code.len()).saturating_add(1) })
                }
                [opcode, ..] => err(at, K::UnknownOpcode { opcode: *opcode }),
                [] => err(at, K::EmptyProgram),
            });
        };
        tokens = tokens.saturating_add(1);
        if tokens > MAX_PROGRAM_TOKENS {
            return Err(err(at, K::ProgramTooLong));
        }
        match token {
            Token::Input(i) if usize::from(i) >= n_inputs => {
                return Err(err(at, K::InputOutOfRange { index: i.into() }));
            }
            Token::Const(i) if usize::from(i) >= n_consts => {
                return Err(err(at, K::ConstOutOfRange { index: i.into() }));
            }
            _ => {}
        }
        let arity = usize::from(token.arity());
        let Some(below) = depth.checked_sub(arity) else {
            return Err(err(at, K::StackUnderflow));
        };
        depth = below.saturating_add(1);
        if depth > declared_depth || depth > MAX_STACK_DEPTH {
            return Err(err(at, K::StackOverflow { declared: declared_depth }));
        }
        deepest = deepest.max(depth);
        rest = tail;
    }
    if depth != 1 {
        return Err(err(base.saturating_add(code.len()), K::Unbalanced { values: depth }));
    }
    Ok(deepest)
}
