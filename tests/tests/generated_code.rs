//! Generated Rust and C against the runtime interpreter, on the golden policies and 300 random
//! ones, on edge-case and random observations, in f32 and f64.
//!
//! - Generated Rust calls the runtime's op table: it must match bit-for-bit, always.
//! - Generated C must match bit-for-bit when the policy uses no transcendental op (`sin cos exp
//!   log tanh`); with them it calls the platform's libm, which differs from the `libm` crate by
//!   an ulp on a few percent of arguments, and the difference is held to the pinned bound below
//!   (`C_TOLERANCE_SCALED_ULPS`; the measurements and the bound are in docs/semantics.md,
//!   "Backends and how exactly they follow this page").

// The public modules and table that build.rs writes into this test are fixtures, not an API.
#![allow(missing_docs)]

use arbitrary::Unstructured;
use dsp_codegen::{FloatType, PolicyFile, Term};
use dsp_runtime::{Policy, Precision};
use dsp_tests::{GeneratedPolicy, c_harness, generate};

include!(concat!(env!("OUT_DIR"), "/generated_policies.rs"));

const OBSERVATIONS_PER_POLICY: usize = 200;

fn observations(policy: &PolicyFile, seed: u64) -> Vec<Vec<f64>> {
    let bytes = generate::seeded_bytes(seed, 64 * 1024);
    let mut u = Unstructured::new(&bytes);
    (0..OBSERVATIONS_PER_POLICY)
        .map(|_| {
            generate::observation(&mut u, policy.observation_size)
                .unwrap_or_else(|_| vec![0.5; policy.observation_size])
        })
        .collect()
}

/// The runtime's actions, as the bits of `T` widened to u64; `None` if the policy cannot be
/// encoded in `T`.
fn runtime_bits<T: Precision>(policy: &PolicyFile, obs: &[Vec<f64>], to_bits: fn(T) -> u64) -> Option<Vec<Vec<u64>>> {
    let bytes = policy.to_bytecode::<T>().ok()?;
    let decoded = Policy::<T>::decode(&bytes).expect("decode");
    let mut scratch = vec![T::ZERO; decoded.stack_depth()];
    let mut act = vec![T::ZERO; decoded.n_outputs()];
    let rows = obs
        .iter()
        .map(|o| {
            let o: Vec<T> = o.iter().map(|&v| T::from_f64(v)).collect();
            decoded.act(&o, &mut act, &mut scratch).expect("sizes");
            act.iter().map(|&a| to_bits(a)).collect()
        })
        .collect();
    Some(rows)
}

fn f32_bits(x: f32) -> u64 {
    u64::from(x.to_bits())
}

fn f64_bits(x: f64) -> u64 {
    x.to_bits()
}

fn parsed(p: &GeneratedPolicy) -> PolicyFile {
    PolicyFile::from_json(p.json).unwrap_or_else(|e| panic!("{}: {e}", p.name))
}

#[test]
fn generated_rust_matches_the_runtime_bit_for_bit() {
    assert!(POLICIES.len() > 300);
    let mut compared = 0;
    for (k, generated) in POLICIES.iter().enumerate() {
        let policy = parsed(generated);
        let obs = observations(&policy, k as u64);
        let want32 = runtime_bits::<f32>(&policy, &obs, f32_bits);
        let want64 = runtime_bits::<f64>(&policy, &obs, f64_bits);
        // The emitter refuses exactly the policies the runtime's encoder refuses.
        assert_eq!(want32.is_some(), generated.act_f32.is_some(), "{}: f32 representability", generated.name);
        assert_eq!(want64.is_some(), generated.act_f64.is_some(), "{}: f64 representability", generated.name);
        for (i, o) in obs.iter().enumerate() {
            if let (Some(want), Some(act)) = (&want32, generated.act_f32) {
                let o32: Vec<f32> = o.iter().map(|&v| v as f32).collect();
                let got: Vec<u64> = act(&o32).into_iter().map(f32_bits).collect();
                assert_eq!(got, want[i], "{} f32 at {o:?}", generated.name);
                compared += 1;
            }
            if let (Some(want), Some(act)) = (&want64, generated.act_f64) {
                let got: Vec<u64> = act(o).into_iter().map(f64_bits).collect();
                assert_eq!(got, want[i], "{} f64 at {o:?}", generated.name);
                compared += 1;
            }
        }
    }
    assert!(compared >= 60_000);
}

/// Distance in units in the last place between two values of one precision (both finite).
fn ulps(a: u64, b: u64, float: FloatType) -> u64 {
    let ordered = |x: u64| -> i128 {
        let (sign, magnitude) = match float {
            FloatType::F32 => (x >> 31 & 1, x & 0x7fff_ffff),
            FloatType::F64 => (x >> 63, x & 0x7fff_ffff_ffff_ffff),
        };
        if sign == 1 { -(magnitude as i128) } else { magnitude as i128 }
    };
    (ordered(a) - ordered(b)).unsigned_abs() as u64
}

/// The value of `terms[*at..]` in precision `T` and the largest finite magnitude of any value
/// computed on the way (the scale against which a backend's rounding differences are measured).
fn eval_with_scale<T: Precision>(terms: &[Term], at: &mut usize, obs: &[T]) -> (T, f64) {
    let term = terms[*at];
    *at += 1;
    let (value, scale) = match term {
        Term::Input(i) => (obs[usize::from(i)], 0.0),
        Term::Const(c) => (T::from_f64(c), 0.0),
        Term::Op(op) if op.arity() == 1 => {
            let (x, s) = eval_with_scale(terms, at, obs);
            (op.apply_unary(x), s)
        }
        Term::Op(op) => {
            let (a, sa) = eval_with_scale(terms, at, obs);
            let (b, sb) = eval_with_scale(terms, at, obs);
            (op.apply_binary(a, b), sa.max(sb))
        }
    };
    let magnitude = value.to_f64().abs();
    (value, if magnitude.is_finite() { scale.max(magnitude) } else { scale })
}

/// The spacing of precision `float` at `x`: one ulp of a value of that magnitude.
fn ulp_at(x: f64, float: FloatType) -> f64 {
    match float {
        FloatType::F32 => {
            let x = (x.abs() as f32).max(f32::MIN_POSITIVE);
            f64::from(x.next_up() - x)
        }
        FloatType::F64 => {
            let x = x.abs().max(f64::MIN_POSITIVE);
            x.next_up() - x
        }
    }
}

fn from_bits(bits: u64, float: FloatType) -> f64 {
    match float {
        FloatType::F32 => f64::from(f32::from_bits(bits as u32)),
        FloatType::F64 => f64::from_bits(bits),
    }
}

struct Comparison {
    actions: usize,
    exact_without_transcendental: usize,
    with_transcendental: usize,
    differing: usize,
    max_ulps: u64,
    /// The largest difference in ulps of the evaluation's scale.
    max_scaled: f64,
    over_bound: Vec<String>,
}

fn compare_c(float: FloatType) -> Comparison {
    let representable = |g: &&GeneratedPolicy| match float {
        FloatType::F32 => g.act_f32.is_some(),
        FloatType::F64 => g.act_f64.is_some(),
    };
    let generated: Vec<&GeneratedPolicy> = POLICIES.iter().filter(representable).collect();
    let policies: Vec<PolicyFile> = generated.iter().map(|g| parsed(g)).collect();
    let obs: Vec<Vec<Vec<f64>>> = policies.iter().enumerate().map(|(k, p)| observations(p, k as u64)).collect();
    let c = c_harness::run(&policies, &obs, float).unwrap_or_else(|e| panic!("{e}"));
    let mut cmp = Comparison {
        actions: 0,
        exact_without_transcendental: 0,
        with_transcendental: 0,
        differing: 0,
        max_ulps: 0,
        max_scaled: 0.0,
        over_bound: Vec::new(),
    };
    for (k, policy) in policies.iter().enumerate() {
        let want = match float {
            FloatType::F32 => runtime_bits::<f32>(policy, &obs[k], f32_bits),
            FloatType::F64 => runtime_bits::<f64>(policy, &obs[k], f64_bits),
        }
        .expect("representable");
        let name = generated[k].name;
        assert_eq!(c[k].len(), want.len(), "{name}: C printed {} rows", c[k].len());
        for (i, (got, want)) in c[k].iter().zip(&want).enumerate() {
            for (a, (&g, &w)) in got.iter().zip(want).enumerate() {
                cmp.actions += 1;
                let transcendental = policy.actions[a].uses_transcendental();
                if !transcendental {
                    assert_eq!(
                        g,
                        w,
                        "{name} {}: C differs from the runtime without a transcendental op at {:?}",
                        float.name(),
                        obs[k][i]
                    );
                    cmp.exact_without_transcendental += 1;
                    continue;
                }
                cmp.with_transcendental += 1;
                if g != w {
                    cmp.differing += 1;
                    let d = ulps(g, w, float);
                    cmp.max_ulps = cmp.max_ulps.max(d);
                    let scale = match float {
                        FloatType::F32 => {
                            let o: Vec<f32> = obs[k][i].iter().map(|&v| v as f32).collect();
                            eval_with_scale(policy.actions[a].terms(), &mut 0, &o).1
                        }
                        FloatType::F64 => eval_with_scale(policy.actions[a].terms(), &mut 0, &obs[k][i]).1,
                    };
                    let scaled = (from_bits(g, float) - from_bits(w, float)).abs() / ulp_at(scale, float);
                    cmp.max_scaled = cmp.max_scaled.max(scaled);
                    if scaled.is_nan() || scaled > C_TOLERANCE_SCALED_ULPS {
                        cmp.over_bound.push(format!(
                            "{name} a{} at {:?}: {d} ulps, {scaled} ulps of the scale {scale:e}",
                            a + 1,
                            obs[k][i]
                        ));
                    }
                }
            }
        }
    }
    eprintln!(
        "C {}: {} actions, {} exact without transcendental ops; {} with them, {} differ, max {} ulps of the action, {} ulps of the scale",
        float.name(),
        cmp.actions,
        cmp.exact_without_transcendental,
        cmp.with_transcendental,
        cmp.differing,
        cmp.max_ulps,
        cmp.max_scaled
    );
    for line in cmp.over_bound.iter().take(20) {
        eprintln!("  {line}");
    }
    cmp
}

/// The pinned bound for C linked against the platform's libm: the difference from the runtime
/// in ulps of the evaluation's scale (the largest finite magnitude computed on the way).
///
/// Why a scale: a libm function differs by at most an ulp of its result, and later additions
/// keep that absolute error while their result may be far smaller (cancellation), so ulps of the
/// action are unbounded (3987 measured) while ulps of the scale are not. Measured here over
/// 300 random policies x 200 edge-case and random observations: at most 3 (f32 and f64).
const C_TOLERANCE_SCALED_ULPS: f64 = 4.0;

#[test]
fn generated_c_matches_the_runtime_f32() {
    let cmp = compare_c(FloatType::F32);
    assert!(cmp.over_bound.is_empty(), "{:#?}", cmp.over_bound);
}

#[test]
fn generated_c_matches_the_runtime_f64() {
    let cmp = compare_c(FloatType::F64);
    assert!(cmp.over_bound.is_empty(), "{:#?}", cmp.over_bound);
}
