//! The numbers environment dynamics are written over: `f64` when an environment steps (with the
//! platform's `sin`/`cos`, as the Python references compute), dual numbers when the stability
//! analysis differentiates the same equations.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// A number the dynamics can be written over: arithmetic, constants, `sin` and `cos`; `f64`
/// here, dual numbers in the stability analysis.
pub trait Real:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// A constant.
    fn lift(x: f64) -> Self;
    /// The sine, argument in radians (for `f64`, the platform's `sin`).
    fn sin(self) -> Self;
    /// The cosine, argument in radians (for `f64`, the platform's `cos`).
    fn cos(self) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn lift(x: f64) -> f64 {
        x
    }
    #[inline(always)]
    fn sin(self) -> f64 {
        f64::sin(self)
    }
    #[inline(always)]
    fn cos(self) -> f64 {
        f64::cos(self)
    }
}
