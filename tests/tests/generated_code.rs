//! Generated Rust and C against the runtime interpreter, on the golden policies and 300 random
//! ones, on edge-case and random observations, in f32 and f64.
//!
//! - Generated Rust calls the runtime's op table: it must match bit-for-bit, always.
//! - Generated C with `--math exact` (the default) calls dsp-math, the runtime's own functions:
//!   it must match bit-for-bit, always, under gcc and clang at every optimization level, with
//!   `-march=native` (FMA) and in GNU modes (`-ffp-contract=fast`), f32 and f64.
//! - Generated C with `--math platform` calls the platform's libm: bit-for-bit without a library
//!   function; with one, the differences are counted and printed (docs/semantics.md), not bounded.
//! - Under `-ffast-math` the generated C refuses to compile; with its override, every action is
//!   still finite and within its bounds.

// The public modules and table that build.rs writes into this test are fixtures, not an API.
#![allow(missing_docs)]

use arbitrary::Unstructured;
use dsp_codegen::{FloatType, Math, PolicyFile};
use dsp_runtime::{Policy, Precision};
use dsp_tests::c_harness::{self, CConfig};
use dsp_tests::{GeneratedPolicy, generate};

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

/// Policies from issue 19, each with the observations at which C once differed from the runtime.
const ISSUE_CASES: &[(&str, &[f64])] = &[
    // Cancellation after a 1-ulp difference in expf: 0.9984651 in the runtime, 1.00153732 in C.
    (
        r#"{"observation_size": 1, "action_bounds": [[-5, 5]], "actions": [{"infix": "(exp(s1) - 1)/s1"}]}"#,
        &[3.8802576e-5, 1e-3, -2.5e-4, 0.1],
    ),
    // gcc folded tanh(-0.0899314) at compile time, correctly rounded, unlike the runtime.
    (
        r#"{"observation_size": 1, "action_bounds": [[-1, 1]], "actions": [{"infix": "tanh(-0.0899314) + 0*s1"}]}"#,
        &[0.0, 1.0, -3.0],
    ),
    // The clip that finite-math-only let gcc drop: sqrt(-2) is NaN, so the action is 0.
    (
        r#"{"observation_size": 1, "action_bounds": [[0, 1]], "actions": [{"prefix": ["square", "sqrt", "s1"]}]}"#,
        &[-2.0, 0.25, 4.0],
    ),
    // Signed zeros: NaN becomes +0, and +0 is within [-0, 0].
    (
        r#"{"observation_size": 1, "action_bounds": [[-0.0, 0]], "actions": [{"prefix": ["s1"]}]}"#,
        &[f64::NAN, -0.0, 0.0, 1.0],
    ),
    // A constant subtree with every function: folded by dsp-codegen with the runtime's semantics.
    (
        r#"{"observation_size": 1, "action_bounds": [[-10, 10]], "actions": [{"infix": "sin(0.7)*cos(2.1) + exp(0.3)/log(5.5) - sqrt(2) + tanh(abs(-0.2)) + s1*log(-1)"}]}"#,
        &[0.0, 2.0],
    ),
];

/// The policies of the C comparisons: the golden and random ones representable in `float`, and
/// the issue's cases; each with its observations.
fn c_cases(float: FloatType) -> (Vec<String>, Vec<PolicyFile>, Vec<Vec<Vec<f64>>>) {
    let representable = |g: &&GeneratedPolicy| match float {
        FloatType::F32 => g.act_f32.is_some(),
        FloatType::F64 => g.act_f64.is_some(),
    };
    let mut names = Vec::new();
    let mut policies = Vec::new();
    let mut obs = Vec::new();
    for (k, g) in POLICIES.iter().enumerate().filter(|(_, g)| representable(g)) {
        let p = parsed(g);
        obs.push(observations(&p, k as u64));
        policies.push(p);
        names.push(g.name.to_string());
    }
    for (i, (json, inputs)) in ISSUE_CASES.iter().enumerate() {
        let p = PolicyFile::from_json(json).unwrap_or_else(|e| panic!("issue case {i}: {e}"));
        obs.push(inputs.iter().map(|&x| vec![x]).collect());
        policies.push(p);
        names.push(format!("issue/{i}"));
    }
    (names, policies, obs)
}

fn runtime_rows(policy: &PolicyFile, obs: &[Vec<f64>], float: FloatType) -> Vec<Vec<u64>> {
    match float {
        FloatType::F32 => runtime_bits::<f32>(policy, obs, f32_bits),
        FloatType::F64 => runtime_bits::<f64>(policy, obs, f64_bits),
    }
    .expect("representable")
}

/// The compilers and flags exact C is checked under. GNU modes contract `a*b + c` into an FMA
/// by default in gcc, and `-march=native` gives FMA instructions on current x86 (and, in gcc,
/// FLT_EVAL_METHOD 16 with AVX512-FP16).
fn exact_configs() -> Vec<CConfig> {
    let mut configs = Vec::new();
    for compiler in ["gcc", "clang"] {
        for flags in [
            &["-std=c99", "-O0"][..],
            &["-std=c99", "-O1"],
            &["-std=c99", "-O2"],
            &["-std=c99", "-O3"],
            &["-std=c99", "-O3", "-march=native"],
            &["-std=gnu11", "-O2", "-march=native"],
        ] {
            configs.push(CConfig::new(compiler, flags));
        }
        // The .h/.c pairs as a user compiles them, one file at a time.
        configs.push(CConfig { separate_units: true, ..CConfig::new(compiler, &["-std=c99", "-O2"]) });
        // Every policy inlined into the caller's loop.
        configs
            .push(CConfig { single_header: true, ..CConfig::new(compiler, &["-std=gnu11", "-O3", "-march=native"]) });
    }
    configs.push(CConfig::new("gcc", &["-std=gnu11", "-O3", "-march=native", "-ffp-contract=fast"]));
    configs.push(CConfig::new("clang", &["-std=gnu11", "-O3", "-march=native", "-ffp-contract=fast"]));
    // Value-changing flags clang 14 predefines no macro for, so the file cannot refuse them:
    // the pragmas, the volatile products and the integer negation and clip undo them.
    configs.push(CConfig::new(
        "clang",
        &[
            "-std=gnu11",
            "-O3",
            "-march=native",
            "-fassociative-math",
            "-freciprocal-math",
            "-fno-signed-zeros",
            "-fno-trapping-math",
            "-fno-math-errno",
            "-ffp-contract=fast",
        ],
    ));
    configs
}

fn exact_c_matches(float: FloatType) {
    let (names, policies, obs) = c_cases(float);
    let want: Vec<Vec<Vec<u64>>> = policies.iter().zip(&obs).map(|(p, o)| runtime_rows(p, o, float)).collect();
    let with_functions = policies.iter().filter(|p| p.actions.iter().any(|e| e.uses_transcendental())).count();
    assert!(with_functions >= 90, "only {with_functions} policies call sin, cos, exp, log or tanh");
    let configs = exact_configs();
    let mut compared = 0usize;
    for config in &configs {
        let c = c_harness::run(&policies, &obs, float, Math::Exact, config).unwrap_or_else(|e| panic!("{e}"));
        for (k, (got, want)) in c.iter().zip(&want).enumerate() {
            assert_eq!(got.len(), want.len(), "{}: C printed {} rows under {}", names[k], got.len(), config.describe());
            for (i, (g, w)) in got.iter().zip(want).enumerate() {
                assert_eq!(
                    g,
                    w,
                    "{} {} under {}: C differs from the runtime at {:?} (policy {})",
                    names[k],
                    float.name(),
                    config.describe(),
                    obs[k][i],
                    policies[k].formulas().join("; ")
                );
                compared += g.len();
            }
        }
    }
    eprintln!(
        "exact C {}: {} policies ({with_functions} calling library functions) x {} observations x {} compiler configurations: {compared} actions, all bit-identical",
        float.name(),
        policies.len(),
        OBSERVATIONS_PER_POLICY,
        configs.len()
    );
}

#[test]
fn exact_c_matches_the_runtime_bit_for_bit_f32() {
    exact_c_matches(FloatType::F32);
}

#[test]
fn exact_c_matches_the_runtime_bit_for_bit_f64() {
    exact_c_matches(FloatType::F64);
}

/// Distance in units in the last place between two values of one precision.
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

fn from_bits(bits: u64, float: FloatType) -> f64 {
    match float {
        FloatType::F32 => f64::from(f32::from_bits(bits as u32)),
        FloatType::F64 => f64::from_bits(bits),
    }
}

/// Platform C: exact where no library function is called; elsewhere the differences are
/// measured and printed (docs/semantics.md quotes them), since the platform's libm has no bound
/// relative to the runtime's.
fn platform_c(float: FloatType) {
    let (names, policies, obs) = c_cases(float);
    let config = CConfig::new("gcc", &["-std=c99", "-O2"]);
    let c = c_harness::run(&policies, &obs, float, Math::Platform, &config).unwrap_or_else(|e| panic!("{e}"));
    let (mut with, mut differing, mut max_ulps, mut max_abs) = (0usize, 0usize, 0u64, 0f64);
    let mut exact = 0usize;
    for (k, policy) in policies.iter().enumerate() {
        let want = runtime_rows(policy, &obs[k], float);
        assert_eq!(c[k].len(), want.len(), "{}", names[k]);
        for (i, (got, want)) in c[k].iter().zip(&want).enumerate() {
            for (a, (&g, &w)) in got.iter().zip(want).enumerate() {
                if !policy.actions[a].uses_transcendental() {
                    assert_eq!(
                        g,
                        w,
                        "{} {}: platform C differs without a library function at {:?}",
                        names[k],
                        float.name(),
                        obs[k][i]
                    );
                    exact += 1;
                    continue;
                }
                with += 1;
                if g != w {
                    differing += 1;
                    max_ulps = max_ulps.max(ulps(g, w, float));
                    max_abs = max_abs.max((from_bits(g, float) - from_bits(w, float)).abs());
                }
            }
        }
    }
    assert!(exact > 10_000 && with > 10_000, "{exact} {with}");
    eprintln!(
        "platform C {} ({}): {exact} actions without library functions, all exact; {with} with them, {differing} ({:.2}%) differ, by up to {max_ulps} ulps of the action and {max_abs:e} absolute",
        float.name(),
        config.describe(),
        100.0 * differing as f64 / with as f64
    );
}

#[test]
fn platform_c_is_exact_without_library_functions_f32() {
    platform_c(FloatType::F32);
}

#[test]
fn platform_c_is_exact_without_library_functions_f64() {
    platform_c(FloatType::F64);
}

/// Every flag gcc and clang predefine a macro for under -ffast-math and its parts is refused.
#[test]
fn fast_math_is_refused_with_an_error() {
    let policy = PolicyFile::from_json(ISSUE_CASES[0].0).unwrap();
    for float in [FloatType::F32, FloatType::F64] {
        let c =
            dsp_codegen::emit_c(&policy, &dsp_codegen::COptions { float, single_header: true, ..Default::default() })
                .unwrap();
        let unit = format!(
            "{}\nvoid use(const {t} *o, {t} *a);\nvoid use(const {t} *o, {t} *a) {{ policy_act(o, a); }}\n",
            c.header,
            t = if float == FloatType::F32 { "float" } else { "double" }
        );
        for (compiler, flags) in [
            ("gcc", &["-ffast-math"][..]),
            ("gcc", &["-Ofast"]),
            ("gcc", &["-ffinite-math-only"]),
            ("gcc", &["-fno-signed-zeros"]),
            // gcc ignores -fassociative-math unless signed zeros and traps are off too.
            ("gcc", &["-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math"]),
            ("gcc", &["-freciprocal-math"]),
            ("gcc", &["-funsafe-math-optimizations"]),
            ("gcc", &["-ffast-math", "-fno-finite-math-only"]),
            ("clang", &["-ffast-math"]),
            ("clang", &["-ffinite-math-only"]),
        ] {
            let mut config = CConfig::new(compiler, &["-std=c99", "-O2"]);
            config.flags.extend(flags.iter().map(|f| f.to_string()));
            let err = c_harness::compile_only(&unit, &config).expect_err(&format!("{compiler} {flags:?} compiled"));
            assert!(err.contains("policy: -ffast-math (or one of its parts)"), "{compiler} {flags:?}: {err}");
        }
        // Excess precision (x87) is refused too: the generated check, after gcc's own <float.h>
        // (which needs no 32-bit C library to compile).
        let start = c.header.find("#if !defined(FLT_EVAL_METHOD)").expect("the FLT_EVAL_METHOD check");
        let end = start + c.header[start..].find("#endif\n#endif\n").expect("its end") + "#endif\n#endif\n".len();
        let check = format!("#include <float.h>\n{}typedef int unit_is_not_empty;\n", &c.header[start..end]);
        let x87 = CConfig::new("gcc", &["-std=c99", "-m32", "-mfpmath=387"]);
        let err = c_harness::compile_only(&check, &x87).expect_err("gcc -m32 -mfpmath=387 compiled");
        assert!(err.contains("policy: FLT_EVAL_METHOD"), "{err}");
        c_harness::compile_only(&check, &CConfig::new("gcc", &["-std=c99", "-m32", "-msse2", "-mfpmath=sse"])).unwrap();
        // And the plain build compiles, so the errors above are the checks, not something else.
        c_harness::compile_only(&unit, &CConfig::new("gcc", &["-std=c99", "-O2"])).unwrap();
    }
}

/// With the override, -ffast-math gives other actions, but each is finite and within bounds.
#[test]
fn fast_math_override_keeps_actions_finite_and_in_bounds() {
    for float in [FloatType::F32, FloatType::F64] {
        let (names, policies, obs) = c_cases(float);
        let mut checked = 0usize;
        for config in [
            CConfig::new("gcc", &["-std=gnu11", "-O3", "-ffast-math"]),
            CConfig::new("clang", &["-std=gnu11", "-O3", "-ffast-math"]),
        ] {
            // Every policy's prefix is p<k>: define each override.
            let mut config = config;
            config.flags.extend((0..policies.len()).map(|k| format!("-DP{k}_ALLOW_FAST_MATH")));
            let c = c_harness::run(&policies, &obs, float, Math::Exact, &config).unwrap_or_else(|e| panic!("{e}"));
            for (k, policy) in policies.iter().enumerate() {
                for (i, row) in c[k].iter().enumerate() {
                    for (a, &bits) in row.iter().enumerate() {
                        let value = from_bits(bits, float);
                        let (lo, hi) = policy.action_bounds[a];
                        let (lo, hi) = (float.round(lo), float.round(hi));
                        assert!(
                            value.is_finite() && lo <= value && value <= hi,
                            "{} a{} under {}: {value} at {:?}, bounds [{lo}, {hi}]",
                            names[k],
                            a + 1,
                            config.describe(),
                            obs[k][i]
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 100_000, "{checked}");
    }
}
