//! The token library the policy generator samples from: operators, constants and inputs.

use dsp_codegen::{Expr, Term};
use dsp_runtime::{Op, Token};

/// One token of the library.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LibraryToken {
    /// A runtime op; its arity is the op's.
    Op(Op),
    /// 0-based input index: `Input(0)` is `s1`.
    Input(u8),
    /// A constant of the library, a leaf.
    Const(f64),
}

impl LibraryToken {
    /// How many children the token takes: the op's arity, 0 for inputs and constants.
    pub fn arity(self) -> usize {
        match self {
            LibraryToken::Op(op) => usize::from(op.arity()),
            LibraryToken::Input(_) | LibraryToken::Const(_) => 0,
        }
    }

    /// The token as text: the op's name, `s1`-style for an input, the constant as dsp-codegen
    /// prints numbers.
    pub fn name(self) -> String {
        match self {
            LibraryToken::Op(op) => op.name().to_string(),
            LibraryToken::Input(i) => format!("s{}", u16::from(i) + 1),
            LibraryToken::Const(c) => dsp_codegen::expr::number_text(c),
        }
    }
}

/// The library: tokens in a fixed order (ops, then constants, then inputs), indexed by `u8`.
#[derive(Clone, Debug, PartialEq)]
pub struct Library {
    tokens: Vec<LibraryToken>,
    consts: Vec<f64>,
    n_inputs: usize,
}

pub use crate::config::LibraryError;

impl Library {
    /// A library from op names and constant values, plus inputs `s1..s{n_inputs}`.
    pub fn new(ops: &[String], consts: &[f64], n_inputs: usize) -> Result<Library, LibraryError> {
        crate::config::check_library(ops, consts, n_inputs)?;
        let ops = ops.iter().filter_map(|name| Op::from_name(name)).map(LibraryToken::Op);
        let consts_tokens = consts.iter().map(|&c| LibraryToken::Const(c));
        let inputs = (0..n_inputs).map(|i| LibraryToken::Input(i as u8));
        let tokens = ops.chain(consts_tokens).chain(inputs).collect();
        Ok(Library { tokens, consts: consts.to_vec(), n_inputs })
    }

    /// How many tokens there are: ops, constants and inputs.
    pub fn len(&self) -> usize {
        self.tokens.len()
    }

    /// Whether there are no tokens (a checked library always has some).
    pub fn is_empty(&self) -> bool {
        self.tokens.is_empty()
    }

    /// The token at `index`; panics when `index` is not below [`Library::len`].
    pub fn token(&self, index: u8) -> LibraryToken {
        self.tokens[usize::from(index)]
    }

    /// Every token in index order: ops, then constants, then inputs.
    pub fn tokens(&self) -> &[LibraryToken] {
        &self.tokens
    }

    /// How many inputs (`s1..`) the library has: the observation size.
    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }

    /// The arity of the token at `index`.
    pub fn arity(&self, index: u8) -> usize {
        self.token(index).arity()
    }

    /// Index of the library token `t`, if present.
    pub fn index_of(&self, t: LibraryToken) -> Option<u8> {
        self.tokens.iter().position(|&u| u == t).map(|i| i as u8)
    }

    /// The constant pool runtime tokens refer to: the library's constants, in order.
    pub fn const_pool(&self) -> &[f64] {
        &self.consts
    }

    /// Runtime tokens for a sampled token sequence (prefix order).
    pub fn runtime_tokens(&self, sequence: &[u8]) -> Vec<Token> {
        sequence
            .iter()
            .map(|&i| match self.token(i) {
                LibraryToken::Op(op) => Token::Op(op),
                LibraryToken::Input(k) => Token::Input(k),
                LibraryToken::Const(c) => {
                    let slot = self.consts.iter().position(|d| d.to_bits() == c.to_bits()).unwrap_or(0);
                    Token::Const(slot as u16)
                }
            })
            .collect()
    }

    /// The expression a sampled sequence stands for.
    pub fn expr(&self, sequence: &[u8]) -> Expr {
        let terms = sequence
            .iter()
            .map(|&i| match self.token(i) {
                LibraryToken::Op(op) => Term::Op(op),
                LibraryToken::Input(k) => Term::Input(k),
                LibraryToken::Const(c) => Term::Const(c),
            })
            .collect();
        // Sequences come from the sampler, whose constraints only complete valid trees.
        Expr::new(terms, self.n_inputs).unwrap_or_else(|e| panic!("sampler produced an invalid expression: {e}"))
    }

    /// Whether found expressions are simplified ([`super::simplify`]): the simplifier writes
    /// `add`, `sub` and `mul`, so the library must have all three.
    pub fn simplifies(&self) -> bool {
        [Op::Add, Op::Sub, Op::Mul].iter().all(|op| self.tokens.contains(&LibraryToken::Op(*op)))
    }

    /// Names for policy.json's `library` field: op names and constants.
    pub fn names(&self) -> Vec<String> {
        self.tokens.iter().filter(|t| !matches!(t, LibraryToken::Input(_))).map(|t| t.name()).collect()
    }
}
