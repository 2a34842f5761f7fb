//! dsp-train: Deep Symbolic Policy search.

pub mod env;
