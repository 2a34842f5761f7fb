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

mod crc32;
mod error;
mod float;
mod op;
mod policy;
mod program;
mod token;

pub use crate::crc32::crc32;
pub use crate::error::{DecodeError, DecodeErrorKind, EncodeError, ProgramError, ProgramErrorKind, SizeError};
pub use crate::float::{Float, Precision};
pub use crate::op::{Notation, OPCODE_CONST, OPCODE_INPUT, Op};
pub use crate::policy::{
    CHECKSUM_LEN, Evaluator, FORMAT_VERSION, HEADER_LEN, MAGIC, Policy, PolicyParts, Programs, finish_action,
};
pub use crate::program::{Program, TokensReversed};
pub use crate::token::{MAX_PROGRAM_TOKENS, MAX_STACK_DEPTH, ProgramShape, Token, check_program};
