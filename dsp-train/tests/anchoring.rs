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
use dsp_train::env::{Env, EnvSpec, ObsPrecision, Registration, Step};
use dsp_train::evaluate::evaluate_hybrid;
use dsp_train::hybrid::Source;
use dsp_train::search::anchoring::{AnchoringConfig, Plan, RoundRecord};
use dsp_train::search::library::Library;
use dsp_train::search::rounds::{Host, Outcome, Rounds};
use dsp_train::search::run::{Observer, RunState};
use dsp_train::search::{RoundResult, Search, SearchError};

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
                reference: None,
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

/// Keeps what the rounds report, and checks each round's frame: the expressions the rounds
/// before it ended with, the anchor for the rest.
#[derive(Default)]
struct Recorder {
    results: Vec<RoundResult>,
    records: Vec<RoundRecord>,
}

impl Recorder {
    /// The held-out mean of each round's hybrid.
    fn heldout(&self) -> Vec<f64> {
        self.results.iter().map(|r| r.heldout.mean).collect()
    }
}

impl Observer for Recorder {
    fn iteration(&self, _: &RunState, _: &Library) {}
    fn checkpoint(&self, _: &RunState) {}
    fn should_stop(&self) -> bool {
        false
    }
}

impl Host for Recorder {
    fn round_started(&mut self, k: usize, _rounds: usize, search: &Search, _states: &[RunState]) {
        for (d, source) in search.frame.sources.iter().enumerate() {
            match self.results.iter().find(|r| r.dim == d) {
                Some(earlier) => assert_eq!(*source, Source::Expr(earlier.expr.clone()), "round {k}, dimension {d}"),
                None => assert_eq!(*source, Source::Anchor, "round {k}, dimension {d}"),
            }
        }
    }

    fn saved_states(&mut self, _: usize, _: &Search) -> Result<Option<Vec<RunState>>, SearchError> {
        Ok(None)
    }

    fn runs_ended(&mut self, _: usize, _: &Search, _: &[RunState]) -> Result<(), SearchError> {
        Ok(())
    }

    fn round_recorded(&mut self, records: &[RoundRecord], result: &RoundResult) -> Result<(), SearchError> {
        assert_eq!(records.last().unwrap().prefix, result.expr.prefix_strings());
        self.results.push(result.clone());
        self.records = records.to_vec();
        Ok(())
    }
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
    let anchor_only = evaluate_hybrid(&plan.start, &registration, 0, 50, None).unwrap();
    assert!(anchor_only.mean < -1e-3, "the anchor is not optimal: {}", anchor_only.mean);

    let rounds = Rounds { registration, spec, config, plan, remote: None };
    let mut host = Recorder::default();
    let Outcome::Finished(finished) = rounds.run(Vec::new(), &mut host).unwrap() else {
        panic!("two symbolic rounds end in a finished policy");
    };
    for (k, r) in host.results.iter().enumerate() {
        let found = dsp_codegen::infix::print(&r.expr);
        assert!(is_twice(&r.expr, r.dim), "round {k}: found a{} = {found}", r.dim + 1);
    }
    assert_eq!(finished.policy.actions.len(), 2);
    for (d, e) in finished.policy.actions.iter().enumerate() {
        assert!(is_twice(e, d), "final a{} = {}", d + 1, dsp_codegen::infix::print(e));
    }
    // The optimum, exactly: x - 0.5 * (2 x) is 0 in floating point.
    assert_eq!(finished.heldout_after.mean, 0.0);
    // Each round improves on the last hybrid: anchor, then one expression, then two.
    let heldout = host.heldout();
    assert_eq!(heldout.len(), 2);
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
    let stats = evaluate_hybrid(&plan.start, &registration(), 7, 1, None).unwrap();
    let x = start(7);
    assert_eq!(stats.mean, -(STEPS as f64) * (x[0] * x[0] + x[1] * x[1]));
}

#[test]
fn an_anchor_that_does_not_fit_is_refused() {
    let spec = EnvSpec { observation_size: 3, ..Toy::new().spec.clone() };
    let err = Plan::new(&spec, &AnchoringConfig::default(), Some(anchor())).unwrap_err();
    assert!(err.message.contains("reads 2 observations"), "{err}");
}

/// [`config`] with a warm start of `episodes` anchor episodes and `budget` expressions.
fn warm_config(episodes: usize, budget: usize) -> SearchConfig {
    let mut c = config();
    c.warm_start.enabled = true;
    c.warm_start.episodes = episodes;
    c.warm_start.budget = budget;
    c
}

/// A stop request from the start: what a signal during the warm start looks like.
struct StopAtOnce;

impl Observer for StopAtOnce {
    fn iteration(&self, _: &RunState, _: &Library) {}
    fn checkpoint(&self, _: &RunState) {}
    fn should_stop(&self) -> bool {
        true
    }
}

#[test]
fn a_warm_start_imitates_the_anchor_and_seeds_the_closed_loop_search() {
    let mut config = warm_config(6, 2000);
    config.warm_start.seeded = 5;
    let spec = Toy::new().spec.clone();
    let anchoring = AnchoringConfig { anchor: "file".into(), ..AnchoringConfig::default() };
    let plan = Plan::new(&spec, &anchoring, Some(anchor())).unwrap();
    let search = Search::round(registration(), config.clone(), plan.start.clone(), 0).unwrap();

    let mut states = search.initial_states();
    let fresh = states.clone();
    search.warm_start(&mut states, &dsp_train::search::run::Silent).unwrap();
    for (state, cold) in states.iter().zip(&fresh) {
        let w = state.warm_start.as_ref().expect("every restart is warmed");
        assert_eq!(w.samples, 6 * STEPS);
        assert_eq!(w.expressions, 2000);
        // 2 tanh(x) on |x| < 0.9 is close to a short expression (2 x, or x + tanh-like terms).
        assert!(w.best_nrmse < 0.2, "restart {}: NRMSE {}", state.restart, w.best_nrmse);
        assert_eq!(w.seeded, 5);
        // The closed-loop search starts over from the trained generator.
        assert_eq!((state.iteration, state.log.len()), (0, 0));
        assert_ne!(state.generator.params(), cold.generator.params());
        // The seeded fits are in the hall of fame with their closed-loop rewards.
        assert_eq!(state.hall.entries.len(), 5);
        assert_eq!(state.best().unwrap().reward, w.best_seeded_reward);
        for e in &state.hall.entries {
            let mut worker = dsp_train::search::run::Scorer::worker(search.scorer());
            let exact =
                dsp_train::search::run::Scorer::score(search.scorer(), &mut worker, &e.tokens, &|| f64::NEG_INFINITY);
            assert_eq!(exact, dsp_train::search::run::Outcome::Exact(e.reward));
        }
    }

    // The same again with one thread and with four: the same generators, bit for bit.
    for threads in [1, 4] {
        let mut again = search.initial_states();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| search.warm_start(&mut again, &dsp_train::search::run::Silent)).unwrap();
        for (a, b) in states.iter().zip(&again) {
            assert_eq!(a.generator.params(), b.generator.params(), "{threads} threads");
            assert_eq!(a.hall, b.hall, "{threads} threads");
        }
    }
    // Warmed states are not warmed twice.
    let mut twice = states.clone();
    search.warm_start(&mut twice, &dsp_train::search::run::Silent).unwrap();
    assert!(twice.iter().zip(&states).all(|(a, b)| a.generator.params() == b.generator.params() && a.hall == b.hall));

    // A stop during the warm start leaves the states as they were.
    let mut stopped = search.initial_states();
    search.warm_start(&mut stopped, &StopAtOnce).unwrap();
    assert!(stopped.iter().all(|s| s.warm_start.is_none() && s.hall.entries.is_empty()));

    // The round then runs from the warm states and finds the optimum.
    search.run(&mut states, &dsp_train::search::run::Silent);
    let (_, best) = search.best(&states).unwrap();
    assert!(
        is_twice(&search.library.expr(&best.tokens), 0),
        "{}",
        dsp_codegen::infix::print(&search.library.expr(&best.tokens))
    );
}

#[test]
fn a_warm_start_needs_an_anchor() {
    let mut config = config();
    config.warm_start.enabled = true;
    let err = config.validate_for(&Toy::new().spec, false).unwrap_err();
    assert_eq!(err.path, "warm_start.enabled");
    let mut config = dsp_train::config::SearchConfig::default();
    config.warm_start.enabled = true;
    config.warm_start.first_seed = config.train_seed + 3;
    assert_eq!(config.validate().unwrap_err().path, "warm_start.first_seed");
}

#[test]
fn warm_rounds_find_the_known_optimum_too() {
    let config = warm_config(4, 1000);
    let spec = Toy::new().spec.clone();
    let anchoring = AnchoringConfig { anchor: "file".into(), ..AnchoringConfig::default() };
    let plan = Plan::new(&spec, &anchoring, Some(anchor())).unwrap();
    let rounds = Rounds { registration: registration(), spec, config, plan, remote: None };
    let mut host = Recorder::default();
    let Outcome::Finished(finished) = rounds.run(Vec::new(), &mut host).unwrap() else {
        panic!("two symbolic rounds end in a finished policy");
    };
    assert_eq!(finished.heldout_after.mean, 0.0);
    assert_eq!(host.results.len(), 2);
    assert!(host.results.iter().all(|r| is_twice(&r.expr, r.dim)));
}

/// Records, per round, the dimension searched and how many iterations each restart ran.
#[derive(Default)]
struct Iterations {
    rounds: Vec<(usize, Vec<usize>)>,
}

impl Observer for Iterations {
    fn iteration(&self, _: &RunState, _: &Library) {}
    fn checkpoint(&self, _: &RunState) {}
    fn should_stop(&self) -> bool {
        false
    }
}

impl Host for Iterations {
    fn saved_states(&mut self, _: usize, _: &Search) -> Result<Option<Vec<RunState>>, SearchError> {
        Ok(None)
    }

    fn runs_ended(&mut self, _: usize, search: &Search, states: &[RunState]) -> Result<(), SearchError> {
        self.rounds.push((search.dim + 1, states.iter().map(|s| s.iteration).collect()));
        Ok(())
    }

    fn round_recorded(&mut self, _: &[RoundRecord], _: &RoundResult) -> Result<(), SearchError> {
        Ok(())
    }
}

#[test]
fn a_dimension_with_a_budget_of_its_own_runs_that_many_iterations() {
    let mut config = config();
    config.early_stop.enabled = false;
    config.constant_optimization.enabled = false;
    config.anchoring.anchor = "file".into();
    config.anchoring.order = vec![2, 1];
    config.anchoring.budgets.insert(1, 700);
    let spec = Toy::new().spec.clone();
    config.validate_for(&spec, true).unwrap();
    let plan = Plan::new(&spec, &config.anchoring, Some(anchor())).unwrap();
    let rounds =
        Rounds { registration: registration(), spec: spec.clone(), config: config.clone(), plan, remote: None };
    let mut host = Iterations::default();
    rounds.run(Vec::new(), &mut host).unwrap();
    // Dimension 2 first, at the search's budget (3000 / 100); then dimension 1 at its own.
    assert_eq!(host.rounds, [(2, vec![30, 30]), (1, vec![7, 7])]);

    // A budget that is no multiple of the batch, or for a dimension that is not searched.
    config.anchoring.budgets.insert(1, 750);
    let e = config.validate_for(&spec, true).unwrap_err();
    assert_eq!(e.path, "anchoring.budgets.1");
    assert!(e.message.contains("multiple of the batch size (100)"), "{}", e.message);
    config.anchoring.budgets = [(3, 700)].into();
    let e = config.validate_for(&spec, true).unwrap_err();
    assert_eq!(
        (e.path.as_str(), e.message.as_str()),
        ("anchoring.budgets", "dimension 3: Toy2-v0 has dimensions 1 to 2")
    );
    config.anchoring.budgets = [(1, 700)].into();
    config.anchoring.order = vec![2];
    config.anchoring.fixed.insert(1, "s1".into());
    let e = config.validate_for(&spec, true).unwrap_err();
    assert_eq!(e.message, "dimension 1: it is fixed, so it is not searched");
}

/// `stall.dims` ends stalled episodes in the rounds of the dimensions it names only, and names
/// only dimensions that a round searches.
#[test]
fn a_stall_rule_for_some_dimensions_applies_in_their_rounds_only() {
    let mut config = config();
    config.anchoring.anchor = "file".into();
    config.anchoring.order = vec![2, 1];
    config.stall = Some(dsp_train::config::Stall { window: 2, min_return: -1.0, dims: Some(vec![2]) });
    let spec = Toy::new().spec.clone();
    config.validate_for(&spec, true).unwrap();
    let plan = Plan::new(&spec, &config.anchoring, Some(anchor())).unwrap();
    let rounds =
        Rounds { registration: registration(), spec: spec.clone(), config: config.clone(), plan, remote: None };
    let first = rounds.round(0, &[]).unwrap();
    assert_eq!((first.dim, first.config.stall.as_ref().map(|s| s.window)), (1, Some(2)));
    let record = RoundRecord {
        round: 1,
        dim: 2,
        expr: "2*s2".into(),
        prefix: vec!["mul".into(), "2".into(), "s2".into()],
        train_reward: 0.0,
        restart: 0,
        policy: String::new(),
        heldout: Default::default(),
        validation: None,
        wall_seconds: 0.0,
        constant_fit: None,
    };
    let second = rounds.round(1, &[record]).unwrap();
    assert_eq!((second.dim, second.config.stall.clone()), (0, None));

    let refused = |dims: Vec<usize>, config: &mut SearchConfig| {
        config.stall.as_mut().unwrap().dims = Some(dims);
        let e = config.validate_for(&spec, true).unwrap_err();
        (e.path, e.message)
    };
    assert_eq!(
        refused(vec![], &mut config),
        ("stall.dims".into(), "names no dimension: leave stall out to end no episode early".into())
    );
    assert_eq!(
        refused(vec![3], &mut config),
        ("stall.dims".into(), "dimension 3: Toy2-v0 has dimensions 1 to 2".into())
    );
    config.anchoring.order = vec![2];
    config.anchoring.fixed.insert(1, "s1".into());
    assert_eq!(
        refused(vec![1], &mut config),
        ("stall.dims".into(), "dimension 1: it is fixed, so it is not searched".into())
    );
}

/// Rounds with `each_round` and the anchor, in a library (`mul` and the constant 1.5) that
/// cannot write the optimal gain 2: a round's fit always has something to gain.
fn each_round_config() -> SearchConfig {
    let mut config = config();
    config.library.ops = vec!["mul".into()];
    config.library.constants = vec![1.5];
    config.budget = 1000;
    config.anchoring.anchor = "file".into();
    config.constant_optimization.each_round = true;
    config.validation.episodes = 50;
    config
}

/// With `constant_optimization.each_round`, a round's expression has its constants fitted
/// within the round's frame before the next round, which then searches against the fitted one;
/// the last round's constants are left to the final fit.
#[test]
fn each_round_fits_its_expression_before_the_next_round_searches() {
    let config = each_round_config();
    let spec = Toy::new().spec.clone();
    config.validate_for(&spec, true).unwrap();
    let plan = Plan::new(&spec, &config.anchoring, Some(anchor())).unwrap();
    let rounds = Rounds { registration: registration(), spec, config, plan, remote: None };
    let mut host = Recorder::default();
    let Outcome::Finished(finished) = rounds.run(Vec::new(), &mut host).unwrap() else {
        panic!("two symbolic rounds end in a finished policy");
    };
    let (first, records) = (&host.results[0], &host.records);
    let fit = records[0].constant_fit.as_ref().expect("the first round's fit is recorded");
    assert!(fit.improved, "{fit:?}");
    assert!(fit.train_reward_after > fit.train_reward_before && fit.validation_after > fit.validation_before);
    assert_eq!(fit.episodes, 8);
    assert!(fit.evaluations > 0 && fit.evaluations <= 200 + 20, "{} evaluations", fit.evaluations);
    // The record holds the fitted expression, which is not the one found, and its hybrid's
    // held-out mean; the found one's hybrid does worse.
    assert_eq!(records[0].prefix, first.expr.prefix_strings());
    assert_ne!(records[0].expr, fit.found);
    assert_eq!(fit.found, dsp_codegen::infix::print(&rounds.round(0, &[]).unwrap().library.expr(&first.found.tokens)));
    let mut as_found = first.hybrid.clone();
    as_found.sources[0] = Source::Expr(dsp_codegen::infix::parse(&fit.found, 2).unwrap());
    let found_heldout = evaluate_hybrid(&as_found, &registration(), 0, 50, None).unwrap().mean;
    assert!(first.heldout.mean > found_heldout, "{} vs {found_heldout}", first.heldout.mean);
    // A resumed search's frame, from the records alone, is the same to the bit.
    let resumed = rounds.round(1, &records[..1]).unwrap();
    assert_eq!(resumed.frame.sources[0], Source::Expr(first.expr.clone()));
    // The fitted dimension uses `add`, which the library lacks: a policy of the round's lists it,
    // so the file reads back.
    let policy = resumed.policy(&host.results[1].found.tokens).unwrap();
    assert!(policy.library.iter().any(|op| op == "add"), "{:?}", policy.library);
    dsp_codegen::PolicyFile::from_json(&policy.to_json()).unwrap();
    // The last round is fitted with the first in the final steps, not alone.
    assert!(records[1].constant_fit.is_none());
    assert!(finished.optimization.is_some());
    // A record without a fit writes no `constant_fit`, as records did before it existed.
    let json = serde_json::to_value(&records[1]).unwrap();
    assert!(json.get("constant_fit").is_none(), "{json}");
    let back: RoundRecord = serde_json::from_value(serde_json::to_value(&records[0]).unwrap()).unwrap();
    assert_eq!(back, records[0]);
}

/// A plan that leaves a dimension on the anchor has no final fit: its last round fits its own.
#[test]
fn each_round_fits_the_last_round_of_a_plan_that_ends_on_the_anchor() {
    let mut config = each_round_config();
    config.anchoring.fixed.insert(2, "anchor".into());
    let spec = Toy::new().spec.clone();
    config.validate_for(&spec, true).unwrap();
    let plan = Plan::new(&spec, &config.anchoring, Some(anchor())).unwrap();
    assert!(!plan.ends_symbolic());
    let rounds = Rounds { registration: registration(), spec, config, plan, remote: None };
    let mut host = Recorder::default();
    assert!(matches!(rounds.run(Vec::new(), &mut host).unwrap(), Outcome::Hybrid));
    let fit = host.records[0].constant_fit.as_ref().expect("the only round's fit is recorded");
    assert!(fit.improved, "{fit:?}");
}
