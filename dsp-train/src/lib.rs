//! dsp-train: Deep Symbolic Policy search.

pub mod anchor;
pub mod env;
