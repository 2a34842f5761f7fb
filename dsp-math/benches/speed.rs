//! Nanoseconds per call: dsp-math's functions (the runtime's libm) against the platform's libm
//! (what `f32::sin` and friends call on a hosted target), on the same arguments.
//! Run with `cargo bench -p dsp-math`; it prints figures, it does not judge them.

use std::hint::black_box;
use std::time::Instant;

const N: usize = 4096;
const ROUNDS: usize = 2000;

fn arguments(low: f64, high: f64) -> Vec<f64> {
    // A fixed, irregular spread over [low, high] (golden-ratio steps).
    (0..N).map(|i| low + (high - low) * ((i as f64 * 0.618_033_988_749_895) % 1.0)).collect()
}

fn time<T: Copy>(args: &[T], f: impl Fn(T) -> T, add: impl Fn(T, T) -> T, zero: T) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        let mut sum = zero;
        for _ in 0..ROUNDS {
            for &x in args {
                sum = add(sum, f(black_box(x)));
            }
        }
        black_box(sum);
        best = best.min(start.elapsed().as_secs_f64() * 1e9 / (ROUNDS * args.len()) as f64);
    }
    best
}

type Pair<T> = (&'static str, extern "C" fn(T) -> T, fn(T) -> T, f64, f64);

fn main() {
    let f32_cases: [Pair<f32>; 7] = [
        ("sinf", dsp_math::dsp_sinf, f32::sin, -10.0, 10.0),
        ("cosf", dsp_math::dsp_cosf, f32::cos, -10.0, 10.0),
        ("expf", dsp_math::dsp_expf, f32::exp, -20.0, 20.0),
        ("logf", dsp_math::dsp_logf, f32::ln, 1e-3, 1e3),
        ("tanhf", dsp_math::dsp_tanhf, f32::tanh, -5.0, 5.0),
        ("sqrtf", dsp_math::dsp_sqrtf, f32::sqrt, 0.0, 1e3),
        ("fabsf", dsp_math::dsp_fabsf, f32::abs, -1e3, 1e3),
    ];
    let f64_cases: [Pair<f64>; 7] = [
        ("sin", dsp_math::dsp_sin, f64::sin, -10.0, 10.0),
        ("cos", dsp_math::dsp_cos, f64::cos, -10.0, 10.0),
        ("exp", dsp_math::dsp_exp, f64::exp, -20.0, 20.0),
        ("log", dsp_math::dsp_log, f64::ln, 1e-3, 1e3),
        ("tanh", dsp_math::dsp_tanh, f64::tanh, -5.0, 5.0),
        ("sqrt", dsp_math::dsp_sqrt, f64::sqrt, 0.0, 1e3),
        ("fabs", dsp_math::dsp_fabs, f64::abs, -1e3, 1e3),
    ];
    println!("{:<8} {:>12} {:>14} {:>8}", "function", "dsp-math ns", "platform ns", "ratio");
    for (name, ours, platform, low, high) in f32_cases {
        let args: Vec<f32> = arguments(low, high).into_iter().map(|x| x as f32).collect();
        let a = time(&args, |x| ours(x), |s, y| s + y, 0.0);
        let b = time(&args, platform, |s, y| s + y, 0.0);
        println!("{name:<8} {a:>12.2} {b:>14.2} {:>8.2}", a / b);
    }
    for (name, ours, platform, low, high) in f64_cases {
        let args = arguments(low, high);
        let a = time(&args, |x| ours(x), |s, y| s + y, 0.0);
        let b = time(&args, platform, |s, y| s + y, 0.0);
        println!("{name:<8} {a:>12.2} {b:>14.2} {:>8.2}", a / b);
    }
}
