#![doc = include_str!("../README.md")]

pub mod emit;
pub mod envs;
pub mod expr;
pub mod infix;
pub mod policy;
pub mod report;

pub use crate::emit::c::{CFiles, COptions, Math, emit_c};
pub use crate::emit::rust::{RustOptions, emit_rust};
pub use crate::emit::{EmitError, FloatType, Name, NameError, check_representable};
pub use crate::expr::{ConstPool, Expr, ExprError, Term};
pub use crate::infix::InfixError;
pub use crate::policy::{Evaluation, PolicyError, PolicyFile, Provenance, RuntimeParts};
pub use crate::report::{Report, report};
