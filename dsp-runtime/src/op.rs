//! The op table: the one definition of every operator of the language.
//!
//! Each entry gives the op's variant, its opcode byte in the bytecode, its name in prefix token
//! lists, how infix text writes it, its arity, and its meaning over any [`Float`]. Everything else
//! (the bytecode encoder and decoder, the interpreter, the code generators, the token library of
//! the trainer, the tests) is derived from this table or matches exhaustively on [`Op`], so adding
//! an op is one entry here and the compiler lists every backend that still has to learn it.
//!
//! Opcodes are append-only: an opcode once published keeps its meaning forever
//! (pinned by the golden test in `tests/bytecode_golden.rs`). The two terminal opcodes,
//! [`OPCODE_INPUT`] and [`OPCODE_CONST`], are defined here too, so this module owns the whole
//! opcode space.
//!
//! This module is a leaf of the crate (it uses only the number types of `float.rs`): the
//! interpreter implements `Executor`, the interface through which the table's dispatch drives a
//! machine, so the dependency points from the interpreter to the table and not back.

use crate::float::{Float, Precision};

/// How infix text writes an op (used by printers and parsers outside this crate).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Notation {
    /// `a <symbol> b`; a higher precedence binds tighter. All infix ops are left-associative.
    Infix {
        /// The operator character, e.g. `+`.
        symbol: char,
        /// Binding strength: `*` and `/` (2) bind tighter than `+` and `-` (1).
        precedence: u8,
    },
    /// `<symbol>x`, binding tighter than every infix op.
    Prefix {
        /// The operator character, e.g. `-`.
        symbol: char,
    },
    /// `name(x)` with the op's name.
    Call,
}

macro_rules! op_table {
    ($(
        $(#[$doc:meta])*
        $variant:ident = $opcode:literal, $name:literal, $notation:expr,
        $arity:ident |$($arg:ident),+| $meaning:expr;
    )+) => {
        /// An operator of the language. See the module documentation and `docs/semantics.md`.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(u8)]
        pub enum Op {
            $($(#[$doc])* $variant = $opcode,)+
        }

        impl Op {
            /// Every op, in opcode order.
            pub const ALL: &'static [Op] = &[$(Op::$variant),+];

            /// The op's name in prefix token lists (`"add"`, `"sin"`, ...).
            pub const fn name(self) -> &'static str {
                match self { $(Op::$variant => $name,)+ }
            }

            /// The number of operands: 1 or 2.
            pub const fn arity(self) -> u8 {
                match self { $(Op::$variant => op_table!(@arity $arity),)+ }
            }

            /// How infix text writes this op.
            pub const fn notation(self) -> Notation {
                match self { $(Op::$variant => $notation,)+ }
            }

            /// The op's byte in the bytecode.
            pub const fn opcode(self) -> u8 {
                self as u8
            }

            /// The op with this opcode byte, if any.
            pub const fn from_opcode(byte: u8) -> Option<Op> {
                match byte { $($opcode => Some(Op::$variant),)+ _ => None }
            }

            /// The op with this name, if any.
            pub fn from_name(name: &str) -> Option<Op> {
                match name { $($name => Some(Op::$variant),)+ _ => None }
            }

            /// One interpreter step: a single `match` on the opcode byte, so that dispatch is
            /// one jump table for ops and terminals alike. Generic over the executor, so that
            /// the scalar and the batched interpreter share this one definition of every op.
            #[inline(always)]
            pub(crate) fn step<T: Precision, E: Executor<T>>(machine: &mut E, opcode: u8) {
                match opcode {
                    $($opcode => machine.$arity(|$($arg),+| $meaning),)+
                    OPCODE_INPUT => machine.input(),
                    OPCODE_CONST => machine.constant(),
                    _ => machine.skip(),
                }
            }

            /// Applies a unary op to `x`. For a binary op this returns `x` unchanged: callers
            /// dispatch on [`Op::arity`] first, as the interpreter does.
            #[inline(always)]
            pub fn apply_unary<T: Float>(self, x: T) -> T {
                match self { $(Op::$variant => op_table!(@unary $arity x |$($arg),+| $meaning),)+ }
            }

            /// Applies a binary op to `(a, b)`, `a` being the first operand in prefix order
            /// (`sub a b` is `a - b`). For a unary op this returns `a` unchanged.
            #[inline(always)]
            pub fn apply_binary<T: Float>(self, a: T, b: T) -> T {
                match self { $(Op::$variant => op_table!(@binary $arity a b |$($arg),+| $meaning),)+ }
            }
        }
    };
    (@arity unary) => { 1 };
    (@arity binary) => { 2 };
    (@unary unary $x:ident |$a:ident| $meaning:expr) => {{ let $a = $x; $meaning }};
    (@unary binary $x:ident |$a:ident, $b:ident| $meaning:expr) => { $x };
    (@binary binary $x:ident $y:ident |$a:ident, $b:ident| $meaning:expr) => {{ let $a = $x; let $b = $y; $meaning }};
    (@binary unary $x:ident $y:ident |$a:ident| $meaning:expr) => {{ let _ = $y; $x }};
}

op_table! {
    /// `a + b`
    Add = 0x01, "add", Notation::Infix { symbol: '+', precedence: 1 }, binary |a, b| a + b;
    /// `a - b`
    Sub = 0x02, "sub", Notation::Infix { symbol: '-', precedence: 1 }, binary |a, b| a - b;
    /// `a * b`
    Mul = 0x03, "mul", Notation::Infix { symbol: '*', precedence: 2 }, binary |a, b| a * b;
    /// `a / b`
    Div = 0x04, "div", Notation::Infix { symbol: '/', precedence: 2 }, binary |a, b| a / b;
    /// `sin(x)`, libm
    Sin = 0x05, "sin", Notation::Call, unary |x| x.sin();
    /// `cos(x)`, libm
    Cos = 0x06, "cos", Notation::Call, unary |x| x.cos();
    /// `exp(x)`, libm
    Exp = 0x07, "exp", Notation::Call, unary |x| x.exp();
    /// natural logarithm, libm
    Log = 0x08, "log", Notation::Call, unary |x| x.ln();
    /// `-x` (flips the sign bit, also of zero)
    Neg = 0x09, "neg", Notation::Prefix { symbol: '-' }, unary |x| -x;
    /// `|x|`, libm
    Abs = 0x0a, "abs", Notation::Call, unary |x| x.abs();
    /// `x * x`
    Square = 0x0b, "square", Notation::Call, unary |x| x * x;
    /// square root, libm (correctly rounded)
    Sqrt = 0x0c, "sqrt", Notation::Call, unary |x| x.sqrt();
    /// hyperbolic tangent, libm
    Tanh = 0x0d, "tanh", Notation::Call, unary |x| x.tanh();
}

impl core::fmt::Display for Op {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// What the op table's dispatch (`Op::step`) drives: the interpreter's scalar and batched
/// machines execute the same ops with the same closures.
pub(crate) trait Executor<T> {
    /// Replaces the top of the stack `x` with `f(x)`, then moves past the opcode.
    fn unary(&mut self, f: impl Fn(T) -> T);
    /// Replaces the top two values with `f(first, second)`, then moves past the opcode; the
    /// first operand in prefix order is the top of the stack.
    fn binary(&mut self, f: impl Fn(T, T) -> T);
    /// Pushes the input named by the byte after the opcode, and moves past both.
    fn input(&mut self);
    /// Pushes the pool constant named by the two bytes after the opcode, and moves past all three.
    fn constant(&mut self);
    /// Moves past a byte that is no opcode (validated code has none).
    fn skip(&mut self);
}

/// Opcode of an input token: followed by one byte, the 0-based input index (`s1` is 0).
pub const OPCODE_INPUT: u8 = 0x40;
/// Opcode of a constant token: followed by two bytes, the little-endian index into the
/// policy's constant pool.
pub const OPCODE_CONST: u8 = 0x41;
