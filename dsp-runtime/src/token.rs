//! Tokens, the words a program is written in, and their byte encoding: [`Token::encode`] and
//! [`Token::decode`] are the one writer and the one reader of a token's bytes (an opcode from
//! the op table, then an input index or a little-endian pool index).

use crate::op::{OPCODE_CONST, OPCODE_INPUT, Op};

/// One token of a program in prefix (pre-order) notation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Token {
    /// An operator; its operands follow it.
    Op(Op),
    /// An input, 0-based: `Input(0)` is written `s1`.
    Input(u8),
    /// A constant: an index into the policy's constant pool.
    Const(u16),
}

impl Token {
    /// The number of operands the token takes (0 for inputs and constants).
    pub const fn arity(self) -> u8 {
        match self {
            Token::Op(op) => op.arity(),
            Token::Input(_) | Token::Const(_) => 0,
        }
    }

    /// Bytes the token takes in the bytecode.
    pub const fn encoded_len(self) -> usize {
        match self {
            Token::Op(_) => 1,
            Token::Input(_) => 2,
            Token::Const(_) => 3,
        }
    }

    /// Writes the token's bytecode; returns the bytes written, `None` if `out` is too short.
    pub(crate) fn encode(self, out: &mut [u8]) -> Option<usize> {
        match self {
            Token::Op(op) => {
                *out.first_mut()? = op.opcode();
                Some(1)
            }
            Token::Input(index) => {
                let [code, i, ..] = out else { return None };
                *code = OPCODE_INPUT;
                *i = index;
                Some(2)
            }
            Token::Const(index) => {
                let [code, lo, hi, ..] = out else {
                    return None;
                };
                let [l, h] = index.to_le_bytes();
                *code = OPCODE_CONST;
                *lo = l;
                *hi = h;
                Some(3)
            }
        }
    }

    /// Reads the token at the start of `code` and returns it with the bytes after it; `None`
    /// if `code` does not start with a complete, known token.
    pub(crate) fn decode(code: &[u8]) -> Option<(Token, &[u8])> {
        match code {
            [OPCODE_INPUT, index, tail @ ..] => Some((Token::Input(*index), tail)),
            [OPCODE_CONST, lo, hi, tail @ ..] => Some((Token::Const(u16::from_le_bytes([*lo, *hi])), tail)),
            [OPCODE_INPUT | OPCODE_CONST, ..] => None,
            [opcode, tail @ ..] => Op::from_opcode(*opcode).map(|op| (Token::Op(op), tail)),
            [] => None,
        }
    }
}

impl core::fmt::Display for Token {
    /// Prefix-list spelling: `add`, `s3`, `c0` (constants by pool index).
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Token::Op(op) => f.write_str(op.name()),
            Token::Input(i) => write!(f, "s{}", u16::from(*i) + 1),
            Token::Const(i) => write!(f, "c{i}"),
        }
    }
}

/// Iterator over a program's tokens in reverse prefix order; see
/// [`Program::tokens_reversed`](crate::Program::tokens_reversed).
#[derive(Clone, Debug)]
pub struct TokensReversed<'a> {
    code: &'a [u8],
}

impl<'a> TokensReversed<'a> {
    /// The tokens of `code`, a program's bytecode; iteration stops at the first byte that does
    /// not start a complete token.
    pub(crate) fn new(code: &'a [u8]) -> Self {
        TokensReversed { code }
    }
}

impl Iterator for TokensReversed<'_> {
    type Item = Token;

    fn next(&mut self) -> Option<Token> {
        let (token, tail) = Token::decode(self.code)?;
        self.code = tail;
        Some(token)
    }
}
