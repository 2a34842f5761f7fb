#![doc = include_str!("../README.md")]
#![no_std]
// The one crate of the workspace with `unsafe`: `#[unsafe(no_mangle)]` (edition 2024 spells
// the attribute that way because an unmangled symbol can collide with another at link time).
// Each function body is safe code calling the runtime's op table; see ARCHITECTURE.md.

use dsp_runtime::Op;

// Hosted targets (the host tests, a Linux controller) get std's panic handler. Bare-metal
// targets get the one below, which no function here reaches in a release build:
// tests/tests/firmware.rs links all of them for thumbv7em and finds no panic symbol.
#[cfg(not(target_os = "none"))]
extern crate std;

#[cfg(target_os = "none")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {}
}

/// One exported function: the op it computes and its C symbols in f32 and f64.
#[derive(Clone, Copy, Debug)]
pub struct Export {
    /// The op of the runtime's table the functions compute.
    pub op: Op,
    /// `float dsp_sinf(float)`.
    pub f32_symbol: &'static str,
    /// The f32 function itself, callable from Rust (the bench and the tests call it).
    pub f32: extern "C" fn(f32) -> f32,
    /// `double dsp_sin(double)`.
    pub f64_symbol: &'static str,
    /// The f64 function itself.
    pub f64: extern "C" fn(f64) -> f64,
}

macro_rules! exports {
    ($($op:ident: $f32:ident, $f64:ident;)+) => {
        $(
            #[doc = concat!("`Op::", stringify!($op), "` in f32, exactly as dsp-runtime computes it.")]
            #[unsafe(no_mangle)]
            pub extern "C" fn $f32(x: f32) -> f32 {
                Op::$op.apply_unary(x)
            }

            #[doc = concat!("`Op::", stringify!($op), "` in f64, exactly as dsp-runtime computes it.")]
            #[unsafe(no_mangle)]
            pub extern "C" fn $f64(x: f64) -> f64 {
                Op::$op.apply_unary(x)
            }
        )+

        /// Every exported function, in op-table order.
        pub const EXPORTS: &[Export] = &[$(Export {
            op: Op::$op,
            f32_symbol: stringify!($f32),
            f32: $f32,
            f64_symbol: stringify!($f64),
            f64: $f64,
        }),+];
    };
}

exports! {
    Sin: dsp_sinf, dsp_sin;
    Cos: dsp_cosf, dsp_cos;
    Exp: dsp_expf, dsp_exp;
    Log: dsp_logf, dsp_log;
    Abs: dsp_fabsf, dsp_fabs;
    Sqrt: dsp_sqrtf, dsp_sqrt;
    Tanh: dsp_tanhf, dsp_tanh;
}

/// The exported function computing `op`, or `None` for the ops C computes with its own IEEE
/// operators (`+ - * /`, negation, `x * x`), which are exact in C as they are in the runtime.
///
/// An exhaustive match, so a new op in the runtime's table is a compile error here until it is
/// either given a function or declared arithmetic.
pub fn export(op: Op) -> Option<&'static Export> {
    let exported = match op {
        Op::Sin | Op::Cos | Op::Exp | Op::Log | Op::Abs | Op::Sqrt | Op::Tanh => true,
        Op::Add | Op::Sub | Op::Mul | Op::Div | Op::Neg | Op::Square => false,
    };
    if exported { EXPORTS.iter().find(|e| e.op == op) } else { None }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::format;

    #[test]
    fn every_function_op_is_exported_once_under_its_own_name() {
        for &op in Op::ALL {
            let n = EXPORTS.iter().filter(|e| e.op == op).count();
            match export(op) {
                Some(e) => {
                    assert_eq!(n, 1, "{op}");
                    assert_eq!(op.arity(), 1, "{op}");
                    assert!(e.f32_symbol.starts_with("dsp_") && e.f32_symbol.ends_with('f'), "{}", e.f32_symbol);
                    assert_eq!(format!("{}f", e.f64_symbol), e.f32_symbol);
                }
                None => assert_eq!(n, 0, "{op} is exported but declared arithmetic"),
            }
        }
    }

    #[test]
    fn each_function_computes_its_op() {
        // Arguments that tell the ops apart, special values included.
        let args = [0.0, -0.0, 0.5, -1.25, 3.0, 1e-7, 88.0, -100.0, f64::INFINITY, f64::NAN, 1e30];
        for e in EXPORTS {
            for &x in &args {
                let want64 = e.op.apply_unary(x);
                let got64 = (e.f64)(x);
                assert!(
                    got64.to_bits() == want64.to_bits() || (got64.is_nan() && want64.is_nan()),
                    "{} {x}",
                    e.f64_symbol
                );
                let x32 = x as f32;
                let want32 = e.op.apply_unary(x32);
                let got32 = (e.f32)(x32);
                assert!(
                    got32.to_bits() == want32.to_bits() || (got32.is_nan() && want32.is_nan()),
                    "{} {x}",
                    e.f32_symbol
                );
            }
        }
        // No two symbols compute the same function: at 0.5 these ops all differ.
        for (i, a) in EXPORTS.iter().enumerate() {
            for b in &EXPORTS[i + 1..] {
                assert_ne!((a.f64)(0.5).to_bits(), (b.f64)(0.5).to_bits(), "{} {}", a.f64_symbol, b.f64_symbol);
                assert_ne!((a.f32)(0.5).to_bits(), (b.f32)(0.5).to_bits(), "{} {}", a.f32_symbol, b.f32_symbol);
            }
        }
    }
}
