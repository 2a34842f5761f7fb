#![doc = include_str!("../README.md")]

pub mod anchor;
pub mod bench;
pub mod config;
pub mod env;
pub mod evaluate;
pub mod hybrid;
pub mod plot;
pub mod rollout;
pub mod search;
pub mod stability;
