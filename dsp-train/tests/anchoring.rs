//! The anchoring algorithm on a toy two-action environment whose optimum is known: the state is
//! two numbers, the step `x <- x - 0.5 a`, the reward `-(x1^2 + x2^2)`. The policy `a = 2 x`
//! (per dimension) zeroes the state in one step, exactly, and earns the best possible return, 0.
//! The anchor is `a = 2 tanh(x)`: good, not optimal.
//!
//! Two rounds must find `a1 = 2 s1` against the anchor, then `a2 = 2 s2` against the first
//! expression, the second round's frame holding the first round's result.

use std::sync::Arc;

use dsp_train::anchor::MlpAnchor;
use dsp_train::config::SearchConfig;
use dsp_train::env::{Env, EnvSpec, ObsPrecision, Reference, Registration, Step};
use dsp_train::evaluate::evaluate_hybrid;
use dsp_train::hybrid::Source;
use dsp_train::search::Search;
use dsp_train::search::anchoring::{AnchoringConfig, Plan, RoundRecord};
use dsp_train::search::run::Silent;

const STEPS: usize = 5;

struct Toy {
    spec: EnvSpec,
    x: [f64; 2],
    t: usize,
}

impl Toy {
    fn new() -> Toy {
        Toy {
            spec: EnvSpec {
                id: "Toy2-v0",
                reference: Reference::Gym0154,
                observation_size: 2,
                action_bounds: vec![(-2.0, 2.0); 2],
                max_episode_steps: STEPS,
                observation_precision: ObsPrecision::F64,
                reward_scale: (-2.0 * STEPS as f64, 0.0),
                summary: "two decoupled integrators",
            },
            x: [0.0; 2],
            t: 0,
        }
    }
}

/// A state in [-0.9, 0.9]^2 from the seed (splitmix64).
fn start(seed: u64) -> [f64; 2] {
    let mut z = seed;
    let mut next = || {
        z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut v = z;
        v = (v ^ (v >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        v = (v ^ (v >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        v ^= v >> 31;
        ((v >> 11) as f64 / (1u64 << 53) as f64) * 1.8 - 0.9
    };
    [next(), next()]
}

impl Env for Toy {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        self.x = start(seed);
        self.t = 0;
        obs.copy_from_slice(&self.x);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        for (x, a) in self.x.iter_mut().zip(action) {
            *x -= 0.5 * a.clamp(-2.0, 2.0);
        }
        self.t += 1;
        obs.copy_from_slice(&self.x);
        Step { reward: -(self.x[0] * self.x[0] + self.x[1] * self.x[1]), terminated: false, truncated: self.t >= STEPS }
    }
}

fn registration() -> Registration {
    Registration::custom("Toy2-v0", || Box::new(Toy::new()))
}

/// `a = 2 tanh(x)`: one linear layer (the identity), tanh squashing to [-2, 2].
fn anchor() -> Arc<MlpAnchor> {
    let json = r#"{
        "format": "dsp-anchor-mlp/1", "env": "Toy2-v0", "obs_dim": 2, "act_dim": 2,
        "time_feature": false, "max_episode_steps": 5,
        "layers": [{"activation": "linear", "weight": [[1, 0], [0, 1]], "bias": [0, 0]}],
        "output": {"squash": "tanh", "low": [-2, -2], "high": [2, 2]}
    }"#;
    Arc::new(MlpAnchor::from_json(json).unwrap())
}

fn config() -> SearchConfig {
    let mut c = SearchConfig::default();
    c.library.ops = ["add", "sub", "mul"].iter().map(|s| s.to_string()).collect();
    c.library.constants = vec![0.5, 2.0];
    c.prior.min_length = 2;
    c.prior.max_length = 9;
    c.prior.soft_length = None;
    c.budget = 3000;
    c.batch_size = 100;
    c.restarts = 2;
    c.train_episodes = 4;
    c.evaluation.episodes = 50;
    c.constant_optimization.evaluations = 200;
    c.constant_optimization.episodes = 8;
    c
}

/// Checks that `expr` computes `2 x_dim` at a few points.
fn is_twice(expr: &dsp_codegen::Expr, dim: usize) -> bool {
    let policy = dsp_codegen::PolicyFile::new(None, 2, vec![(-100.0, 100.0)], vec![expr.clone()]).unwrap();
    let bytes = policy.to_bytecode::<f64>().unwrap();
    let p = dsp_runtime::Policy::<f64>::decode(&bytes).unwrap();
    [[0.3, -0.7], [-0.45, 0.2], [0.8, 0.05]].iter().all(|x| {
        let mut a = [0.0];
        p.act(x, &mut a, &mut [0.0; 32]).unwrap();
        (a[0] - 2.0 * x[dim]).abs() < 1e-12
    })
}

#[test]
fn two_rounds_find_the_known_optimum_dimension_by_dimension() {
    let registration = registration();
    let spec = Toy::new().spec.clone();
    let config = config();
    let anchoring = AnchoringConfig { anchor: "file".into(), ..AnchoringConfig::default() };
    let plan = Plan::new(&spec, &anchoring, Some(anchor())).unwrap();
    assert_eq!(plan.rounds, [0, 1]);
    assert_eq!(plan.start.sources, [Source::Anchor, Source::Anchor]);
    let anchor_only = evaluate_hybrid(&plan.start, &registration, 0, 50).unwrap();
    assert!(anchor_only.mean < -1e-3, "the anchor is not optimal: {}", anchor_only.mean);

    let mut records: Vec<RoundRecord> = Vec::new();
    let mut heldout = Vec::new();
    for (k, &dim) in plan.rounds.iter().enumerate() {
        let frame = plan.after(&records).unwrap();
        // The frame: earlier rounds' expressions, the anchor after.
        for (d, source) in frame.sources.iter().enumerate() {
            if d < dim {
                assert!(matches!(source, Source::Expr(_)), "round {k}: dimension {d} should be fixed");
            } else {
                assert_eq!(*source, Source::Anchor);
            }
        }
        let search = Search::round(registration, config.clone(), frame, dim).unwrap();
        let mut states = search.initial_states();
        search.run(&mut states, &Silent);
        let result = search.round_result(&states).unwrap();
        assert!(
            is_twice(&result.expr, dim),
            "round {k}: found a{} = {}",
            dim + 1,
            dsp_codegen::infix::print(&result.expr)
        );
        heldout.push(result.heldout.mean);
        records.push(RoundRecord {
            round: k + 1,
            dim: dim + 1,
            expr: dsp_codegen::infix::print(&result.expr),
            prefix: result.expr.prefix_strings(),
            train_reward: result.found.reward,
            restart: result.restart,
            policy: result.hybrid.describe(),
            heldout: dsp_train::search::evaluation_of(&result.heldout, &config),
            wall_seconds: 0.0,
        });
        if k + 1 == plan.rounds.len() {
            let finished = search.finish(&states).unwrap();
            assert_eq!(finished.policy.actions.len(), 2);
            for (d, e) in finished.policy.actions.iter().enumerate() {
                assert!(is_twice(e, d), "final a{} = {}", d + 1, dsp_codegen::infix::print(e));
            }
            // The optimum, exactly: x - 0.5 * (2 x) is 0 in floating point.
            assert_eq!(finished.heldout_after.mean, 0.0);
        }
    }
    // Each round improves on the last hybrid: anchor, then one expression, then two.
    assert!(heldout[0] > anchor_only.mean, "{heldout:?} vs anchor {}", anchor_only.mean);
    assert_eq!(heldout[1], 0.0);
}

#[test]
fn without_an_anchor_the_other_dimensions_are_zero() {
    let spec = Toy::new().spec.clone();
    let anchoring = AnchoringConfig { anchor: "none".into(), ..AnchoringConfig::default() };
    let plan = Plan::new(&spec, &anchoring, None).unwrap();
    assert_eq!(plan.start.sources, [Source::Zero, Source::Zero]);
    // a = 0 leaves the state where it starts: the return is -5 |x0|^2 per episode.
    let stats = evaluate_hybrid(&plan.start, &registration(), 7, 1).unwrap();
    let x = start(7);
    assert_eq!(stats.mean, -(STEPS as f64) * (x[0] * x[0] + x[1] * x[1]));
}

#[test]
fn an_anchor_that_does_not_fit_is_refused() {
    let spec = EnvSpec { observation_size: 3, ..Toy::new().spec.clone() };
    let err = Plan::new(&spec, &AnchoringConfig::default(), Some(anchor())).unwrap_err();
    assert!(err.message.contains("reads 2 observations"), "{err}");
}
