//! The bytecode container, both directions: [`PolicyParts::encode`] writes it and [`decode`]
//! validates it, section by section, for [`crate::Policy::decode`]. The format is specified
//! byte by byte in `docs/bytecode.md`; a token's own bytes are `token.rs`'s.
//!
//! Layout: a 16-byte header (magic, version, precision width, inputs, outputs, constant count,
//! declared stack depth, total length), the `(low, high)` bounds of each output, the constant
//! pool, each program as a `u16` length and its code in reverse prefix order, and a CRC-32.

use core::marker::PhantomData;

use crate::crc32::crc32;
use crate::error::{DecodeError, DecodeErrorKind, EncodeError};
use crate::float::{Float, Precision};
use crate::limits::{MAX_PROGRAM_TOKENS, MAX_STACK_DEPTH};
use crate::op::{OPCODE_CONST, OPCODE_INPUT};
use crate::program::{Program, StackDepth, check_program};
use crate::token::Token;

/// The first four bytes of every policy.
pub const MAGIC: [u8; 4] = *b"DSPB";
/// The format version this crate reads and writes.
pub const FORMAT_VERSION: u8 = 1;
/// Bytes before the first action bound.
pub const HEADER_LEN: usize = 16;
/// Bytes of the trailing CRC-32.
pub const CHECKSUM_LEN: usize = 4;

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

    /// Validates, then writes the bytecode at the start of `out`; returns the part of `out`
    /// written, [`PolicyParts::encoded_len`] bytes (like postcard's `to_slice`).
    ///
    /// ```
    /// use dsp_runtime::{Op, Policy, PolicyParts, Token};
    /// let program = [Token::Op(Op::Neg), Token::Input(0)];
    /// let parts = PolicyParts { n_inputs: 1, bounds: &[(-1.0f64, 1.0)], consts: &[], programs: &[&program] };
    /// let mut buffer = [0u8; 128];
    /// let bytes = parts.encode(&mut buffer).unwrap();
    /// assert_eq!(bytes.len(), parts.encoded_len().unwrap());
    /// assert_eq!(Policy::<f64>::decode(bytes).unwrap().n_outputs(), 1);
    /// ```
    pub fn encode<'o>(&self, out: &'o mut [u8]) -> Result<&'o mut [u8], EncodeError> {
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
        Ok(w.out)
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

/// The sections of validated bytecode, as [`decode`] found them: the header's counts and
/// zero-copy views of the bounds, the constant pool and the programs.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Sections<'a> {
    pub(crate) n_inputs: usize,
    pub(crate) n_outputs: usize,
    pub(crate) n_consts: usize,
    pub(crate) stack_depth: usize,
    bounds: &'a [u8],
    consts: &'a [u8],
    programs: &'a [u8],
    pub(crate) checksum: u32,
    pub(crate) len: usize,
}

impl<'a> Sections<'a> {
    /// The `(low, high)` bounds of each output, in order.
    #[inline]
    pub(crate) fn bounds<T: Precision>(&self) -> impl Iterator<Item = (T, T)> + 'a {
        self.bounds.chunks_exact(2 * T::WIDTH).map(|pair| {
            let (lo, hi) = pair.split_at(T::WIDTH);
            (T::from_le_slice(lo).unwrap_or(T::ZERO), T::from_le_slice(hi).unwrap_or(T::ZERO))
        })
    }

    /// The bounds of output `output`.
    pub(crate) fn bound<T: Precision>(&self, output: usize) -> Option<(T, T)> {
        let w = T::WIDTH;
        let pair = self.bounds.get(output * 2 * w..(output + 1) * 2 * w)?;
        let (lo, hi) = pair.split_at(w);
        Some((T::from_le_slice(lo)?, T::from_le_slice(hi)?))
    }

    /// Pool constant `index`.
    pub(crate) fn constant<T: Precision>(&self, index: usize) -> Option<T> {
        let w = T::WIDTH;
        T::from_le_slice(self.consts.get(index * w..(index + 1) * w)?)
    }

    /// The programs, one per output.
    #[inline]
    pub(crate) fn programs<T: Precision>(&self) -> Programs<'a, T> {
        Programs { rest: self.programs, consts: self.consts, _precision: PhantomData }
    }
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

/// Validates `bytes` completely as bytecode of precision `T` and returns its sections. Never
/// panics, whatever the bytes.
pub(crate) fn decode<T: Precision>(bytes: &[u8]) -> Result<Sections<'_>, DecodeError> {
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
    Ok(Sections {
        n_inputs,
        n_outputs,
        n_consts,
        stack_depth: declared_depth,
        bounds,
        consts,
        programs,
        checksum: stored,
        len: declared,
    })
}

/// Iterator over a policy's programs; see [`Policy::programs`](crate::Policy::programs).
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
        Some(Program::new(code, self.consts))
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
    let mut stack = StackDepth::default();
    let mut tokens: usize = 0;
    while !rest.is_empty() {
        // Offsets are bounded by the input's length, so saturation never bites.
        let at = base.saturating_add(code.len().saturating_sub(rest.len()));
        let Some((token, tail)) = Token::decode(rest) else {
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
        let Some(depth) = stack.push(token) else {
            return Err(err(at, K::StackUnderflow));
        };
        if depth > declared_depth || depth > MAX_STACK_DEPTH {
            return Err(err(at, K::StackOverflow { declared: declared_depth }));
        }
        rest = tail;
    }
    if stack.depth() != 1 {
        return Err(err(base.saturating_add(code.len()), K::Unbalanced { values: stack.depth() }));
    }
    Ok(stack.deepest())
}
