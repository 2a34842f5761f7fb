//! The scalar types the language computes in.
//!
//! Every transcendental function goes through `libm`, never through `std` or the platform's C
//! library: `libm` is the same code on the host that trains a policy and on the microcontroller
//! that runs it, which is what makes their results bit-identical (see `docs/semantics.md`).

use core::ops::{Add, Div, Mul, Neg, Sub};

/// A number type the language can be evaluated in.
///
/// Implemented here for `f32` and `f64`. Other crates implement it for types that carry more than
/// a value through the same expression, e.g. dual numbers for exact derivatives; the meaning of
/// every op is then still the one in [`crate::Op`].
pub trait Float:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// Positive zero: what a non-finite action becomes.
    const ZERO: Self;
    /// Sine (radians).
    fn sin(self) -> Self;
    /// Cosine (radians).
    fn cos(self) -> Self;
    /// `e^x`.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// Neither NaN nor infinite.
    fn is_finite(self) -> bool;
}

/// A [`Float`] that bytecode can store: a fixed width and an exact little-endian encoding.
pub trait Precision: Float {
    /// The byte width, which is also the precision tag in the bytecode header.
    const WIDTH: usize;
    /// Reads a value from exactly `WIDTH` little-endian bytes; `None` for any other length.
    fn from_le_slice(bytes: &[u8]) -> Option<Self>;
    /// Writes the value into exactly `WIDTH` bytes; `None` for any other length.
    fn write_le(self, out: &mut [u8]) -> Option<()>;
    /// The nearest value of this precision to an `f64` (round to nearest, ties to even).
    fn from_f64(x: f64) -> Self;
    /// The exact `f64` value of this number.
    fn to_f64(self) -> f64;
}

macro_rules! impl_float {
    ($t:ty, $width:literal, $sin:ident, $cos:ident, $exp:ident, $log:ident, $sqrt:ident, $tanh:ident, $fabs:ident) => {
        impl Float for $t {
            const ZERO: Self = 0.0;
            #[inline(always)]
            fn sin(self) -> Self {
                libm::$sin(self)
            }
            #[inline(always)]
            fn cos(self) -> Self {
                libm::$cos(self)
            }
            #[inline(always)]
            fn exp(self) -> Self {
                libm::$exp(self)
            }
            #[inline(always)]
            fn ln(self) -> Self {
                libm::$log(self)
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                libm::$sqrt(self)
            }
            #[inline(always)]
            fn tanh(self) -> Self {
                libm::$tanh(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                libm::$fabs(self)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
        }

        impl Precision for $t {
            const WIDTH: usize = $width;
            #[inline(always)]
            fn from_le_slice(bytes: &[u8]) -> Option<Self> {
                let array: [u8; $width] = bytes.try_into().ok()?;
                Some(<$t>::from_le_bytes(array))
            }
            #[inline]
            fn write_le(self, out: &mut [u8]) -> Option<()> {
                let array: &mut [u8; $width] = out.try_into().ok()?;
                *array = self.to_le_bytes();
                Some(())
            }
            #[inline(always)]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    };
}

impl_float!(f32, 4, sinf, cosf, expf, logf, sqrtf, tanhf, fabsf);
impl_float!(f64, 8, sin, cos, exp, log, sqrt, tanh, fabs);
