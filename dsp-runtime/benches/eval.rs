//! Nanoseconds per policy evaluation: the bytecode interpreter against the same expressions
//! written natively in Rust, in f32 and f64. Run with `cargo bench -p dsp-runtime`.
//!
//! Both sides compute the complete action (expression, non-finite rule, clip) over the same 4096
//! observation vectors, cycled, so neither can fold the work away.

use std::hint::black_box;
use std::time::Instant;

use dsp_runtime::{Float, Op, Policy, PolicyParts, Precision, Token, finish_action};

use Op::*;
use Token::{Const as C, Input as S};

const fn op(o: Op) -> Token {
    Token::Op(o)
}

struct Case {
    name: &'static str,
    n_inputs: usize,
    consts: &'static [f64],
    tokens: &'static [Token],
}

// Inputs are 0-based in tokens: S(2) is s3.
const CASES: [Case; 3] = [
    Case { name: "10*s3 + s4", n_inputs: 4, consts: &[10.0], tokens: &[op(Add), op(Mul), C(0), S(2), S(3)] },
    Case {
        name: "-2*s2 - (8*s2 + 2*s3)/s1",
        n_inputs: 3,
        consts: &[-2.0, 8.0, 2.0],
        tokens: &[op(Sub), op(Mul), C(0), S(1), op(Div), op(Add), op(Mul), C(1), S(1), op(Mul), C(2), S(2), S(0)],
    },
    Case {
        name: "s1 + 5*s4 + s5 + s6 + sin(s2) + sin(s2 + s4 + s5) + 0.19",
        n_inputs: 8,
        consts: &[5.0, 0.19],
        tokens: &[
            op(Add),
            op(Add),
            op(Add),
            op(Add),
            op(Add),
            op(Add),
            S(0),
            op(Mul),
            C(0),
            S(3),
            S(4),
            S(5),
            op(Sin),
            S(1),
            op(Sin),
            op(Add),
            op(Add),
            S(1),
            S(3),
            S(4),
            C(1),
        ],
    },
];

#[inline(always)]
fn native<T: Float + Precision>(case: usize, s: &[T]) -> T {
    let c = T::from_f64;
    let raw = match case {
        0 => c(10.0) * s[2] + s[3],
        1 => c(-2.0) * s[1] - (c(8.0) * s[1] + c(2.0) * s[2]) / s[0],
        _ => s[0] + c(5.0) * s[3] + s[4] + s[5] + s[1].sin() + (s[1] + s[3] + s[4]).sin() + c(0.19),
    };
    finish_action(raw, c(-1.0), c(1.0))
}

const OBS: usize = 4096;

fn observations<T: Precision>(n: usize) -> Vec<Vec<T>> {
    // A fixed xorshift stream of values in [-1, 1), away from zero for the division.
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    (0..OBS)
        .map(|_| {
            (0..n)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    let u = (x >> 11) as f64 / (1u64 << 53) as f64;
                    T::from_f64(if u < 0.5 { u - 1.0 } else { u })
                })
                .collect()
        })
        .collect()
}

/// Median over repetitions of the mean ns per call of `f` over all observations.
fn time_ns(mut f: impl FnMut(usize) -> f64) -> f64 {
    let rounds = 200;
    let mut samples = Vec::new();
    let mut sink = 0.0;
    for rep in 0..31 {
        let start = Instant::now();
        for _ in 0..rounds {
            for i in 0..OBS {
                sink += f(i);
            }
        }
        let ns = start.elapsed().as_nanos() as f64 / (rounds * OBS) as f64;
        if rep > 0 {
            samples.push(ns);
        }
    }
    black_box(sink);
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

fn bench<T: Float + Precision>(precision: &str) {
    for (k, case) in CASES.iter().enumerate() {
        let consts: Vec<T> = case.consts.iter().map(|&c| T::from_f64(c)).collect();
        let bounds = [(T::from_f64(-1.0), T::from_f64(1.0))];
        let parts = PolicyParts { n_inputs: case.n_inputs, bounds: &bounds, consts: &consts, programs: &[case.tokens] };
        let mut bytes = vec![0u8; parts.encoded_len().expect("valid case")];
        parts.encode(&mut bytes).expect("encodes");
        let policy = Policy::<T>::decode(&bytes).expect("decodes");
        let obs = observations::<T>(case.n_inputs);
        let mut scratch = vec![T::ZERO; policy.stack_depth()];
        let mut action = [T::ZERO];

        // The two must agree before their speed is compared.
        for o in &obs {
            policy.act(o, &mut action, &mut scratch).expect("sizes");
            assert_eq!(action[0].to_f64().to_bits(), native(k, o).to_f64().to_bits());
        }

        let interpreted = time_ns(|i| {
            policy.act(black_box(&obs[i]), &mut action, &mut scratch).expect("sizes");
            action[0].to_f64()
        });
        let compiled = time_ns(|i| native(black_box(k), black_box(&obs[i])).to_f64());
        println!(
            "{precision}  {:<58} interpreter {:>6.2} ns   native {:>6.2} ns   ratio {:>4.2}   ({} bytes, stack {})",
            case.name,
            interpreted,
            compiled,
            interpreted / compiled,
            bytes.len(),
            policy.stack_depth()
        );
    }
}

fn main() {
    bench::<f32>("f32");
    bench::<f64>("f64");
}
