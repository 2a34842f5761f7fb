//! Dual numbers: a value and its derivatives with respect to up to four state variables, so
//! that evaluating the policy and the dynamics on them yields the exact Jacobian (forward-mode
//! automatic differentiation, no finite differences).

use std::ops::{Add, Div, Mul, Neg, Sub};

use dsp_runtime::Float;

use crate::env::real::Real;

/// The most state variables differentiated at once.
pub const DIM: usize = 4;

/// A value and its partial derivatives with respect to the state variables (up to [`DIM`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dual {
    /// The function's value at the point of evaluation.
    pub value: f64,
    /// `grad[i]` is the derivative with respect to the `i`-th variable; unused entries are 0.
    pub grad: [f64; DIM],
}

impl Dual {
    /// A constant: `value` with every derivative 0.
    pub fn constant(value: f64) -> Dual {
        Dual { value, grad: [0.0; DIM] }
    }

    /// The `i`-th variable, at `value`.
    pub fn variable(value: f64, i: usize) -> Dual {
        let mut grad = [0.0; DIM];
        grad[i] = 1.0;
        Dual { value, grad }
    }

    /// `f(self)` with derivative `df` at the value.
    fn chain(self, value: f64, df: f64) -> Dual {
        Dual { value, grad: self.grad.map(|g| g * df) }
    }
}

impl Add for Dual {
    type Output = Dual;
    fn add(self, o: Dual) -> Dual {
        let mut grad = self.grad;
        for (g, h) in grad.iter_mut().zip(o.grad) {
            *g += h;
        }
        Dual { value: self.value + o.value, grad }
    }
}

impl Sub for Dual {
    type Output = Dual;
    fn sub(self, o: Dual) -> Dual {
        self + (-o)
    }
}

impl Mul for Dual {
    type Output = Dual;
    fn mul(self, o: Dual) -> Dual {
        let mut grad = [0.0; DIM];
        for (k, g) in grad.iter_mut().enumerate() {
            *g = self.grad[k] * o.value + self.value * o.grad[k];
        }
        Dual { value: self.value * o.value, grad }
    }
}

impl Div for Dual {
    type Output = Dual;
    fn div(self, o: Dual) -> Dual {
        let mut grad = [0.0; DIM];
        for (k, g) in grad.iter_mut().enumerate() {
            *g = (self.grad[k] * o.value - self.value * o.grad[k]) / (o.value * o.value);
        }
        Dual { value: self.value / o.value, grad }
    }
}

impl Neg for Dual {
    type Output = Dual;
    fn neg(self) -> Dual {
        Dual { value: -self.value, grad: self.grad.map(|g| -g) }
    }
}

/// Ordered by value: the clip in the action rule compares values, and a clipped action is a
/// constant (zero derivative).
impl PartialOrd for Dual {
    fn partial_cmp(&self, o: &Dual) -> Option<std::cmp::Ordering> {
        self.value.partial_cmp(&o.value)
    }
}

/// The policy language's ops on dual numbers: the runtime's op table applies them.
impl Float for Dual {
    const ZERO: Dual = Dual { value: 0.0, grad: [0.0; DIM] };
    fn sin(self) -> Dual {
        self.chain(libm::sin(self.value), libm::cos(self.value))
    }
    fn cos(self) -> Dual {
        self.chain(libm::cos(self.value), -libm::sin(self.value))
    }
    fn exp(self) -> Dual {
        let e = libm::exp(self.value);
        self.chain(e, e)
    }
    fn ln(self) -> Dual {
        self.chain(libm::log(self.value), 1.0 / self.value)
    }
    fn sqrt(self) -> Dual {
        let r = libm::sqrt(self.value);
        self.chain(r, 0.5 / r)
    }
    fn tanh(self) -> Dual {
        let t = libm::tanh(self.value);
        self.chain(t, 1.0 - t * t)
    }
    fn abs(self) -> Dual {
        let s = if self.value.is_sign_negative() { -1.0 } else { 1.0 };
        self.chain(libm::fabs(self.value), s)
    }
    fn is_finite(self) -> bool {
        self.value.is_finite()
    }
}

/// The environments' dynamics on dual numbers.
impl Real for Dual {
    fn lift(x: f64) -> Dual {
        Dual::constant(x)
    }
    fn sin(self) -> Dual {
        Float::sin(self)
    }
    fn cos(self) -> Dual {
        Float::cos(self)
    }
}
