#![doc = include_str!("../README.md")]

pub mod anchor;
pub mod bench;
pub mod config;
/// The environments, from their own crate (the paths `dsp_train::env::...` stay valid).
pub use dsp_envs as env;
pub mod evaluate;
pub mod hybrid;
pub mod plot;
pub mod remote;
pub mod rollout;
pub mod search;
pub mod stability;
