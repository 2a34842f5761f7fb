#![doc = include_str!("../README.md")]
#![no_std]
#![forbid(unsafe_code)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing,
        clippy::unreachable,
        clippy::todo,
        clippy::unimplemented
    )
)]

// Dependencies between the modules point one way, in this order (each uses only modules
// before it): crc32, float, limits; op (the table); error; token (a token's bytes);
// interpreter; program (validity, stack depth, the program view); bytecode (the container's
// encoder and decoder); policy (evaluation). ARCHITECTURE.md has the code map.
mod bytecode;
mod crc32;
mod error;
mod float;
mod interpreter;
mod limits;
mod op;
mod policy;
mod program;
mod token;

pub use crate::bytecode::{CHECKSUM_LEN, FORMAT_VERSION, HEADER_LEN, MAGIC, PolicyParts, Programs};
pub use crate::crc32::crc32;
pub use crate::error::{DecodeError, DecodeErrorKind, EncodeError, ProgramError, ProgramErrorKind, SizeError};
pub use crate::float::{Float, Precision};
pub use crate::limits::{MAX_PROGRAM_TOKENS, MAX_STACK_DEPTH};
pub use crate::op::{Notation, OPCODE_CONST, OPCODE_INPUT, Op};
pub use crate::policy::{Evaluator, Policy, finish_action};
pub use crate::program::{Program, ProgramShape, check_program};
pub use crate::token::{Token, TokensReversed};
