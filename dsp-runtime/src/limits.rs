//! The language's size limits, which validation enforces and error messages quote.

/// The most tokens one program may have.
pub const MAX_PROGRAM_TOKENS: usize = 4096;
/// The deepest evaluation stack one program may need.
pub const MAX_STACK_DEPTH: usize = 1024;
