//! Error types. Small, hand-written, `Copy`, and each names where the problem is.

use core::fmt;

use crate::limits::{MAX_PROGRAM_TOKENS, MAX_STACK_DEPTH};

/// Why a token list is not a valid program. `position` is the index of the offending token in
/// prefix order (the list's length for a missing operand).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProgramError {
    /// The offending token's index in prefix order.
    pub position: usize,
    /// What is wrong there.
    pub kind: ProgramErrorKind,
}

/// The kinds of [`ProgramError`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProgramErrorKind {
    /// A program needs at least one token.
    Empty,
    /// More than [`crate::MAX_PROGRAM_TOKENS`] tokens.
    TooLong,
    /// The expression was complete before this token.
    TrailingTokens,
    /// The token list ended with operands still missing.
    Incomplete {
        /// Operands still missing at the end.
        missing: usize,
    },
    /// An input index (0-based) not below the number of inputs.
    InputOutOfRange {
        /// The input's index.
        index: usize,
    },
    /// A constant index not below the size of the constant pool.
    ConstOutOfRange {
        /// The constant's pool index.
        index: usize,
    },
    /// The evaluation stack would exceed [`crate::MAX_STACK_DEPTH`].
    TooDeep {
        /// The depth the program needs.
        depth: usize,
    },
}

impl fmt::Display for ProgramError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.kind {
            ProgramErrorKind::Empty => write!(f, "empty program"),
            ProgramErrorKind::TooLong => {
                write!(f, "program longer than {MAX_PROGRAM_TOKENS} tokens")
            }
            ProgramErrorKind::TrailingTokens => {
                write!(f, "token {}: the expression is already complete", self.position)
            }
            ProgramErrorKind::Incomplete { missing } => {
                write!(f, "incomplete expression: {missing} operand(s) missing after token {}", self.position)
            }
            ProgramErrorKind::InputOutOfRange { index } => {
                write!(f, "token {}: input s{} does not exist", self.position, index + 1)
            }
            ProgramErrorKind::ConstOutOfRange { index } => {
                write!(f, "token {}: constant {index} is not in the pool", self.position)
            }
            ProgramErrorKind::TooDeep { depth } => {
                write!(f, "evaluation stack depth {depth} exceeds the limit {MAX_STACK_DEPTH}")
            }
        }
    }
}

impl core::error::Error for ProgramError {}

/// Why a policy cannot be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EncodeError {
    /// A policy has 1 to 255 outputs.
    OutputCount {
        /// The number of programs given.
        outputs: usize,
    },
    /// A policy has at most 255 inputs.
    InputCount {
        /// The number of inputs given.
        inputs: usize,
    },
    /// One `(low, high)` pair per output.
    BoundsCount {
        /// The number of pairs given.
        bounds: usize,
        /// The number of outputs (programs).
        outputs: usize,
    },
    /// Bounds must be finite with `low <= high`.
    BadBounds {
        /// The output whose bounds are bad.
        output: usize,
    },
    /// At most 65535 pool constants.
    ConstCount {
        /// The number of constants given.
        consts: usize,
    },
    /// Constants must be finite.
    NonFiniteConst {
        /// The constant's pool index.
        index: usize,
    },
    /// A program is invalid.
    Program {
        /// The output whose program it is.
        output: usize,
        /// What is wrong with it.
        error: ProgramError,
    },
    /// A program's code exceeds 65535 bytes.
    ProgramTooBig {
        /// The output whose program it is.
        output: usize,
    },
    /// The output buffer is shorter than [`crate::PolicyParts::encoded_len`].
    BufferTooSmall {
        /// The encoded length.
        needed: usize,
    },
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            EncodeError::OutputCount { outputs } => {
                write!(f, "{outputs} outputs: a policy has 1 to 255")
            }
            EncodeError::InputCount { inputs } => {
                write!(f, "{inputs} inputs: a policy has at most 255")
            }
            EncodeError::BoundsCount { bounds, outputs } => {
                write!(f, "{bounds} action bounds for {outputs} outputs")
            }
            EncodeError::BadBounds { output } => {
                write!(f, "output {output}: action bounds must be finite with low <= high")
            }
            EncodeError::ConstCount { consts } => {
                write!(f, "{consts} constants: the pool holds at most 65535")
            }
            EncodeError::NonFiniteConst { index } => {
                write!(f, "constant {index} is not finite")
            }
            EncodeError::Program { output, error } => write!(f, "output {output}: {error}"),
            EncodeError::ProgramTooBig { output } => {
                write!(f, "output {output}: program code exceeds 65535 bytes")
            }
            EncodeError::BufferTooSmall { needed } => {
                write!(f, "output buffer too small: {needed} bytes needed")
            }
        }
    }
}

impl core::error::Error for EncodeError {}

/// Why bytes are not a valid policy. `offset` is the byte offset in the input where the problem
/// was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecodeError {
    /// Byte offset in the input.
    pub offset: usize,
    /// What is wrong there.
    pub kind: DecodeErrorKind,
}

/// The kinds of [`DecodeError`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeErrorKind {
    /// The input ends before `needed` bytes.
    Truncated {
        /// The length the input would need.
        needed: usize,
    },
    /// The first four bytes are not `DSPB`.
    BadMagic,
    /// A format version this decoder does not know.
    UnsupportedVersion {
        /// The header's version byte.
        version: u8,
    },
    /// The header's precision byte is neither 4 (f32) nor 8 (f64).
    UnknownPrecision {
        /// The header's precision byte.
        width: u8,
    },
    /// The bytecode is for another precision than the one asked for.
    PrecisionMismatch {
        /// The stored width in bytes.
        stored: u8,
        /// The width of the type asked for.
        requested: u8,
    },
    /// The input goes on after the declared length.
    TrailingBytes {
        /// The length the header declares (or where the last program ends).
        declared: usize,
    },
    /// The CRC-32 does not match: the bytes were corrupted.
    BadChecksum {
        /// The CRC-32 in the bytes.
        stored: u32,
        /// The CRC-32 of the bytes before it.
        computed: u32,
    },
    /// A header count is out of range (zero outputs, say).
    BadCount,
    /// Action bounds that are not finite with `low <= high`.
    BadBounds {
        /// The output whose bounds are bad.
        output: usize,
    },
    /// A non-finite constant.
    NonFiniteConst {
        /// The constant's pool index.
        index: usize,
    },
    /// A byte that is no opcode.
    UnknownOpcode {
        /// The byte.
        opcode: u8,
    },
    /// An op without enough operands.
    StackUnderflow,
    /// The stack grows beyond the header's declared maximum depth.
    StackOverflow {
        /// The header's declared depth.
        declared: usize,
    },
    /// A program leaves more than one value.
    Unbalanced {
        /// Values left on the stack.
        values: usize,
    },
    /// An empty program.
    EmptyProgram,
    /// More than [`crate::MAX_PROGRAM_TOKENS`] tokens.
    ProgramTooLong,
    /// An input index not below the number of inputs.
    InputOutOfRange {
        /// The input's index.
        index: usize,
    },
    /// A constant index not below the pool size.
    ConstOutOfRange {
        /// The constant's pool index.
        index: usize,
    },
    /// The declared maximum stack depth is not the programs' actual maximum.
    DepthMismatch {
        /// The header's declared depth.
        declared: usize,
        /// The deepest stack of any program.
        actual: usize,
    },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "byte {}: ", self.offset)?;
        match self.kind {
            DecodeErrorKind::Truncated { needed } => {
                write!(f, "truncated: {needed} bytes needed")
            }
            DecodeErrorKind::BadMagic => write!(f, "not dsp bytecode (bad magic)"),
            DecodeErrorKind::UnsupportedVersion { version } => {
                write!(f, "unsupported format version {version}")
            }
            DecodeErrorKind::UnknownPrecision { width } => {
                write!(f, "unknown precision byte {width}")
            }
            DecodeErrorKind::PrecisionMismatch { stored, requested } => {
                write!(f, "bytecode is f{} but f{} was requested", u32::from(stored) * 8, u32::from(requested) * 8)
            }
            DecodeErrorKind::TrailingBytes { declared } => {
                write!(f, "trailing bytes after the declared length {declared}")
            }
            DecodeErrorKind::BadChecksum { stored, computed } => {
                write!(f, "checksum mismatch (stored {stored:#010x}, computed {computed:#010x})")
            }
            DecodeErrorKind::BadCount => write!(f, "count out of range"),
            DecodeErrorKind::BadBounds { output } => {
                write!(f, "output {output}: bounds not finite with low <= high")
            }
            DecodeErrorKind::NonFiniteConst { index } => {
                write!(f, "constant {index} is not finite")
            }
            DecodeErrorKind::UnknownOpcode { opcode } => {
                write!(f, "unknown opcode {opcode:#04x}")
            }
            DecodeErrorKind::StackUnderflow => write!(f, "stack underflow"),
            DecodeErrorKind::StackOverflow { declared } => {
                write!(f, "stack deeper than the declared {declared}")
            }
            DecodeErrorKind::Unbalanced { values } => {
                write!(f, "program leaves {values} values instead of 1")
            }
            DecodeErrorKind::EmptyProgram => write!(f, "empty program"),
            DecodeErrorKind::ProgramTooLong => write!(f, "program longer than {MAX_PROGRAM_TOKENS} tokens"),
            DecodeErrorKind::InputOutOfRange { index } => {
                write!(f, "input s{} does not exist", index + 1)
            }
            DecodeErrorKind::ConstOutOfRange { index } => {
                write!(f, "constant {index} is not in the pool")
            }
            DecodeErrorKind::DepthMismatch { declared, actual } => {
                write!(f, "declared stack depth {declared}, programs need {actual}")
            }
        }
    }
}

impl core::error::Error for DecodeError {}

/// A buffer passed to an evaluation has the wrong size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SizeError {
    /// The observation slice has `got` values; the policy reads `expected`.
    Inputs {
        /// Values the policy reads.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// The action slice has `got` values; the policy writes `expected`.
    Outputs {
        /// Values the policy writes.
        expected: usize,
        /// Slots given.
        got: usize,
    },
    /// The scratch stack has `got` slots; the policy needs `needed`.
    Scratch {
        /// Slots the policy needs.
        needed: usize,
        /// Slots given.
        got: usize,
    },
}

impl fmt::Display for SizeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            SizeError::Inputs { expected, got } => {
                write!(f, "{got} observation values given, the policy reads {expected}")
            }
            SizeError::Outputs { expected, got } => {
                write!(f, "{got} action slots given, the policy writes {expected}")
            }
            SizeError::Scratch { needed, got } => {
                write!(f, "{got} scratch slots given, the policy needs {needed}")
            }
        }
    }
}

impl core::error::Error for SizeError {}
