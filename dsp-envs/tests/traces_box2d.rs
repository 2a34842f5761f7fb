//! Replays the reference trajectories of the Box2D environments (`scripts/record_traces.py`,
//! committed under `tests/traces/`) through the native ones.
//!
//! The references run Box2D r253 (inside pybox2d), the native environments Box2D 2.3.1 (inside
//! `wrapped2d`, used as published). The two engines differ in `b2Sweep::Advance`, which rounds
//! differently when continuous collision sub-steps a time of impact; everything else is
//! reproduced exactly: with continuous collision switched off in both engines (Python:
//! `world.continuousPhysics = False`), every recorded step of all four environments, replayed
//! with the recorded actions, matched bit for bit. With it on, as the references run:
//! - LunarLander matches bit for bit until its legs touch the ground (the first impact), then
//!   stays close with identical flags and episode lengths;
//! - BipedalWalker already sub-steps in the step `reset` runs (a lower leg swings into the
//!   ground), so it differs by about 1e-7 from the first observation on, and drifts apart within
//!   tens of steps: its returns are compared statistically instead, over 100 seeds and two
//!   fixed policies.
//!
//! Run with `-- --nocapture` to see the measured figures.
#![cfg(feature = "box2d")]

use dsp_envs::{self as env, Env, Step};
use dsp_train::anchor::MlpAnchor;
use serde::Deserialize;

#[derive(Deserialize)]
struct Trace {
    env: String,
    stack: String,
    initial_states: Vec<Initial>,
    episodes: Vec<Episode>,
    #[serde(default)]
    returns: Vec<Returns>,
}

#[derive(Deserialize)]
struct Initial {
    seed: u64,
    obs: Vec<f64>,
}

#[derive(Deserialize)]
struct Episode {
    seed: u64,
    driver: String,
    actions: Vec<Vec<f64>>,
    obs: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

/// Full-episode returns for seeds `first_seed ..`, one per seed.
#[derive(Deserialize)]
struct Returns {
    driver: String,
    first_seed: u64,
    returns: Vec<f64>,
    lengths: Vec<usize>,
}

fn load(path: &str) -> Trace {
    let full = format!("{}/tests/traces/{path}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&full).unwrap_or_else(|e| panic!("{full}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{full}: {e}"))
}

fn make(trace: &Trace) -> Box<dyn Env> {
    env::make(&format!("{}:{}", trace.stack, trace.env)).unwrap()
}

fn anchor(file: &str) -> MlpAnchor {
    let path = format!("{}/../dsp-train/anchors/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    MlpAnchor::from_json(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// The initial observation of every seed in `initial_states`: how many are bit-exact, and the
/// largest difference of the others.
fn initial_states(trace: &Trace) -> (usize, f64) {
    let mut env = make(trace);
    let mut obs = vec![0.0; env.spec().observation_size];
    let (mut exact, mut max_diff) = (0, 0.0f64);
    for init in &trace.initial_states {
        env.reset(init.seed, &mut obs);
        if bits(&obs) == bits(&init.obs) {
            exact += 1;
        }
        max_diff = max_diff.max(max_abs_diff(&obs, &init.obs));
    }
    assert_eq!(trace.initial_states.len(), 7);
    (exact, max_diff)
}

// ---------------------------------------------------------------------------------------------
// LunarLander: every recorded step.

/// How closely the native lander followed one trace.
#[derive(Default)]
struct LanderReplay {
    steps: usize,
    exact_steps: usize,
    max_obs_diff: f64,
    max_reward_diff: f64,
}

/// Replays every recorded episode with its recorded actions. Flags must be identical at every
/// step, and every step before the first leg contact (in the reference's observation) bit-exact.
fn replay_lander(trace: &Trace) -> LanderReplay {
    let mut env = make(trace);
    let mut obs = vec![0.0; env.spec().observation_size];
    let mut replay = LanderReplay::default();
    for ep in &trace.episodes {
        let label = format!("{} {} seed {} ({})", trace.stack, trace.env, ep.seed, ep.driver);
        env.reset(ep.seed, &mut obs);
        assert_eq!(bits(&obs), bits(&ep.obs[0]), "{label}: reset");
        let mut landed = false;
        for (t, action) in ep.actions.iter().enumerate() {
            let step = env.step(action, &mut obs);
            let want = &ep.obs[t + 1];
            assert_eq!(
                (step.terminated, step.truncated),
                (ep.terminated[t], ep.truncated[t]),
                "{label} step {t}: flags"
            );
            let exact = bits(&obs) == bits(want) && step.reward.to_bits() == ep.rewards[t].to_bits();
            landed |= want[6] == 1.0 || want[7] == 1.0;
            assert!(
                exact || landed,
                "{label} step {t}, before touchdown: {obs:?} vs {want:?}, reward {} vs {}",
                step.reward,
                ep.rewards[t]
            );
            replay.steps += 1;
            replay.exact_steps += usize::from(exact);
            replay.max_obs_diff = replay.max_obs_diff.max(max_abs_diff(&obs, want));
            replay.max_reward_diff = replay.max_reward_diff.max((step.reward - ep.rewards[t]).abs());
        }
    }
    println!(
        "{} {}: {} steps, {} bit-exact; max |obs diff| {:.3e}, max |reward diff| {:.3e}",
        trace.stack, trace.env, replay.steps, replay.exact_steps, replay.max_obs_diff, replay.max_reward_diff
    );
    replay
}

/// Runs `policy` closed loop for a full episode; returns (return, length, final step).
fn run_episode(env: &mut dyn Env, seed: u64, mut policy: impl FnMut(&[f64], usize, &mut [f64])) -> (f64, usize, Step) {
    let spec = env.spec().clone();
    let mut obs = vec![0.0; spec.observation_size];
    let mut action = vec![0.0; spec.action_size()];
    env.reset(seed, &mut obs);
    let mut total = 0.0;
    let mut steps = 0;
    loop {
        policy(&obs, steps, &mut action);
        let step = env.step(&action, &mut obs);
        total += step.reward;
        steps += 1;
        if step.done() {
            return (total, steps, step);
        }
    }
}

/// How closely the native lander's anchor returns follow the recorded 100-episode block.
struct LanderReturns {
    same_length: usize,
    exact: usize,
    max_diff: f64,
}

fn lander_anchor_returns(trace: &Trace) -> LanderReturns {
    let policy = anchor("LunarLanderContinuous-v2.json");
    let block = &trace.returns[0];
    assert_eq!(block.driver, "anchor");
    let mut env = make(trace);
    let mut result = LanderReturns { same_length: 0, exact: 0, max_diff: 0.0 };
    for (k, (&want, &length)) in block.returns.iter().zip(&block.lengths).enumerate() {
        let (total, steps, _) = run_episode(&mut *env, block.first_seed + k as u64, |o, t, a| policy.act(o, t, a));
        result.same_length += usize::from(steps == length);
        result.exact += usize::from(total.to_bits() == want.to_bits());
        result.max_diff = result.max_diff.max((total - want).abs());
    }
    println!(
        "{} {} anchor returns, seeds {}..{}: {} of {} the same length, {} bit-exact, max |diff| {:.3e}",
        trace.stack,
        trace.env,
        block.first_seed,
        block.first_seed + block.returns.len() as u64 - 1,
        result.same_length,
        block.returns.len(),
        result.exact,
        result.max_diff
    );
    result
}

#[test]
fn lunar_lander_v2_matches_gym_0_15_4() {
    let trace = load("gym-0.15.4/LunarLanderContinuous-v2.json");
    assert_eq!(initial_states(&trace), (7, 0.0));
    // Measured: 1533 steps, 1083 bit-exact; every episode bit-exact until touchdown, then off
    // by at most 2.94e-3 in the observation (random seed 2) and 9.84e-3 in the reward; the
    // anchor episodes by at most 9.6e-7 and 1.4e-4.
    let replay = replay_lander(&trace);
    assert_eq!(replay.steps, 1533);
    assert!(replay.exact_steps >= 1083);
    assert!(replay.max_obs_diff <= 3e-3);
    assert!(replay.max_reward_diff <= 1e-2);
    // Measured: 100 of 100 the same length, 40 returns bit-exact, max |diff| 7.05e-2.
    let returns = lander_anchor_returns(&trace);
    assert_eq!(returns.same_length, 100);
    assert!(returns.exact >= 40);
    assert!(returns.max_diff <= 7.1e-2);
}

#[test]
fn lunar_lander_v3_matches_gymnasium() {
    let trace = load("gymnasium-1/LunarLanderContinuous-v3.json");
    assert_eq!(initial_states(&trace), (7, 0.0));
    // Measured: 1155 steps, 1034 bit-exact; every episode bit-exact until touchdown, then off
    // by at most 4.8e-7 in the observation and 1.7e-5 in the reward.
    let replay = replay_lander(&trace);
    assert_eq!(replay.steps, 1155);
    assert!(replay.exact_steps >= 1034);
    assert!(replay.max_obs_diff <= 4.8e-7);
    assert!(replay.max_reward_diff <= 1.7e-5);
    // Measured: 99 of 100 the same length (seed 59 rests 25 steps later), 50 returns
    // bit-exact, max |diff| 3.35e-2.
    let returns = lander_anchor_returns(&trace);
    assert!(returns.same_length >= 99);
    assert!(returns.exact >= 50);
    assert!(returns.max_diff <= 3.4e-2);
}

// ---------------------------------------------------------------------------------------------
// BipedalWalker: the first steps, then returns.

/// For each recorded episode (200 steps each), how many first steps are bit-exact and how many
/// stay within `tolerance` of the reference (observation and reward).
fn walker_prefixes(trace: &Trace, tolerance: f64) -> Vec<(usize, usize)> {
    let mut env = make(trace);
    let mut obs = vec![0.0; env.spec().observation_size];
    let mut prefixes = Vec::new();
    for ep in &trace.episodes {
        env.reset(ep.seed, &mut obs);
        let mut exact = bits(&obs) == bits(&ep.obs[0]);
        let mut close = true;
        let (mut exact_steps, mut close_steps) = (0, 0);
        for (t, action) in ep.actions.iter().enumerate() {
            let step = env.step(action, &mut obs);
            let want = &ep.obs[t + 1];
            let reward_diff = (step.reward - ep.rewards[t]).abs();
            let same_flags = (step.terminated, step.truncated) == (ep.terminated[t], ep.truncated[t]);
            exact &= same_flags && bits(&obs) == bits(want) && step.reward.to_bits() == ep.rewards[t].to_bits();
            close &= same_flags && max_abs_diff(&obs, want) <= tolerance && reward_diff <= tolerance;
            exact_steps += usize::from(exact);
            close_steps += usize::from(close);
            if step.done() {
                break;
            }
        }
        println!(
            "{} {} seed {} ({}): first {exact_steps} steps bit-exact, first {close_steps} within {tolerance:e}",
            trace.stack, trace.env, ep.seed, ep.driver
        );
        prefixes.push((exact_steps, close_steps));
    }
    prefixes
}

/// numpy's `RandomState(k)` for an int `k`, the recorder's `random` driver
/// (`RandomState(12345 + seed).uniform(low, high)` each step). An int seed takes numpy's
/// `mt19937_seed` path (Knuth's linear initialisation), not the `init_by_array` that gym's
/// hashed seeds take, which is all `dsp_envs::numpy` provides.
struct IntSeededRandomState {
    mt: [u32; 624],
    pos: usize,
}

impl IntSeededRandomState {
    fn new(seed: u32) -> IntSeededRandomState {
        let mut mt = [0u32; 624];
        mt[0] = seed;
        for i in 1..624 {
            mt[i] = 1_812_433_253u32.wrapping_mul(mt[i - 1] ^ (mt[i - 1] >> 30)).wrapping_add(i as u32);
        }
        IntSeededRandomState { mt, pos: 624 }
    }

    fn next_u32(&mut self) -> u32 {
        if self.pos == 624 {
            for i in 0..624 {
                let y = (self.mt[i] & 0x8000_0000) | (self.mt[(i + 1) % 624] & 0x7fff_ffff);
                let odd = if y & 1 != 0 { 0x9908_b0df } else { 0 };
                self.mt[i] = self.mt[(i + 397) % 624] ^ (y >> 1) ^ odd;
            }
            self.pos = 0;
        }
        let mut y = self.mt[self.pos];
        self.pos += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^ (y >> 18)
    }

    /// `uniform(low, high)` over a box: one 53-bit double per dimension, in order.
    fn uniform(&mut self, bounds: &[(f64, f64)], out: &mut [f64]) {
        for (slot, &(low, high)) in out.iter_mut().zip(bounds) {
            let a = f64::from(self.next_u32() >> 5);
            let b = f64::from(self.next_u32() >> 6);
            let u = (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0;
            *slot = low + (high - low) * u;
        }
    }
}

const RANDOM_DRIVER_SEED_OFFSET: u32 = 12345;

/// The recorded `random` episodes' actions are this generator's, bit for bit.
fn random_driver_reproduces_recorded_actions(trace: &Trace) {
    let bounds = make(trace).spec().action_bounds.clone();
    let mut action = vec![0.0; bounds.len()];
    let random = trace.episodes.iter().filter(|ep| ep.driver == "random");
    for ep in random {
        let mut rng = IntSeededRandomState::new(RANDOM_DRIVER_SEED_OFFSET + ep.seed as u32);
        for recorded in &ep.actions {
            rng.uniform(&bounds, &mut action);
            assert_eq!(bits(&action), bits(recorded), "seed {}", ep.seed);
        }
    }
}

/// Two-sample statistics of native against reference returns.
struct Comparison {
    welch_t: f64,
    ks_d: f64,
    ks_critical: f64,
    falls_z: f64,
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// The largest gap between the two empirical distribution functions.
fn kolmogorov_smirnov(a: &[f64], b: &[f64]) -> f64 {
    let cdf = |sample: &[f64], x: f64| sample.iter().filter(|&&v| v <= x).count() as f64 / sample.len() as f64;
    a.iter().chain(b).map(|&x| (cdf(a, x) - cdf(b, x)).abs()).fold(0.0, f64::max)
}

/// Whether an episode fell. The walker ends early either by falling (-100) or by reaching the
/// far end, worth about 300; a fall also forgoes the rest of the course, so its return stays
/// below 250. The reference blocks record only returns and lengths, so both samples are
/// classified this way.
fn fell(total: f64, length: usize, max_episode_steps: usize) -> bool {
    length < max_episode_steps && total < 250.0
}

fn compare(label: &str, native: &[f64], native_falls: usize, reference: &Returns) -> Comparison {
    let (n, m) = (native.len() as f64, reference.returns.len() as f64);
    let (native_mean, native_std) = mean_std(native);
    let (ref_mean, ref_std) = mean_std(&reference.returns);
    let welch_t = (native_mean - ref_mean) / (native_std * native_std / n + ref_std * ref_std / m).sqrt();
    let ks_d = kolmogorov_smirnov(native, &reference.returns);
    // c(alpha) sqrt((n + m) / (n m)) with c(alpha) = sqrt(-ln(alpha / 2) / 2), alpha = 0.001.
    let alpha: f64 = 0.001;
    let ks_critical = (-(alpha / 2.0).ln() / 2.0).sqrt() * ((n + m) / (n * m)).sqrt();
    let ref_falls =
        reference.returns.iter().zip(&reference.lengths).filter(|&(&total, &length)| fell(total, length, 1600)).count();
    // Two-proportion z with the pooled fall rate.
    let pooled = (native_falls + ref_falls) as f64 / (n + m);
    let spread = (pooled * (1.0 - pooled) * (1.0 / n + 1.0 / m)).sqrt();
    let falls_z = if spread > 0.0 { (native_falls as f64 / n - ref_falls as f64 / m) / spread } else { 0.0 };
    println!(
        "{label}: native {native_mean:.2} ± {native_std:.2}, reference {ref_mean:.2} ± {ref_std:.2}; \
         Welch t {welch_t:.2}; KS D {ks_d:.3} (critical {ks_critical:.3}); falls {native_falls} vs {ref_falls} (z {falls_z:.2})"
    );
    Comparison { welch_t, ks_d, ks_critical, falls_z }
}

/// Runs the recorded drivers natively over the returns blocks' seeds, full episodes, and
/// compares the returns with the reference's.
fn walker_returns_match(trace: &Trace) {
    let policy = anchor("BipedalWalker-v2.json");
    let mut env = make(trace);
    let spec = env.spec().clone();
    for block in &trace.returns {
        let mut returns = Vec::new();
        let (mut falls, mut minus_100_endings) = (0, 0);
        for k in 0..block.returns.len() as u64 {
            let seed = block.first_seed + k;
            let mut rng = IntSeededRandomState::new(RANDOM_DRIVER_SEED_OFFSET + seed as u32);
            let (total, length, last) = run_episode(&mut *env, seed, |obs, t, action| match block.driver.as_str() {
                "anchor" => policy.act(obs, t, action),
                "random" => rng.uniform(&spec.action_bounds, action),
                other => panic!("unknown driver {other}"),
            });
            returns.push(total);
            falls += usize::from(fell(total, length, spec.max_episode_steps));
            minus_100_endings += usize::from(last.terminated && last.reward == -100.0);
        }
        // The classification agrees with the native episodes' actual endings.
        assert_eq!(falls, minus_100_endings);
        let label = format!("{} {} {}", trace.stack, trace.env, block.driver);
        let c = compare(&label, &returns, falls, block);
        assert!(c.welch_t.abs() < 3.3, "{label}: Welch t {}", c.welch_t);
        assert!(c.ks_d < c.ks_critical, "{label}: KS D {}", c.ks_d);
        assert!(c.falls_z.abs() < 3.3, "{label}: falls z {}", c.falls_z);
    }
}

#[test]
fn bipedal_walker_v2_follows_gym_0_15_4() {
    let trace = load("gym-0.15.4/BipedalWalker-v2.json");
    // Measured: seeds 2 and 4 bit-exact; the others sub-step an impact in reset's step and
    // differ by at most 2.24e-7.
    let (exact, max_diff) = initial_states(&trace);
    assert!(exact >= 2 && max_diff <= 2.3e-7, "{exact} exact, {max_diff:e}");
    // Measured (anchor seeds 0, 1, 2, random seed 0): no step bit-exact, the first
    // 45 / 96 / 84 / 67 steps within 1e-4.
    for (_, close) in walker_prefixes(&trace, 1e-4) {
        assert!(close >= 45, "{close}");
    }
    random_driver_reproduces_recorded_actions(&trace);
    walker_returns_match(&trace);
}

#[test]
fn bipedal_walker_v3_follows_gymnasium() {
    let trace = load("gymnasium-1/BipedalWalker-v3.json");
    // Measured: seeds 2 and 1000000 bit-exact, the others within 1.2e-7.
    let (exact, max_diff) = initial_states(&trace);
    assert!(exact >= 2 && max_diff <= 1.2e-7, "{exact} exact, {max_diff:e}");
    // Measured (anchor seeds 0, 1, 2, random seed 0): no step bit-exact, the first
    // 92 / 66 / 59 / 200 steps within 1e-4.
    for (_, close) in walker_prefixes(&trace, 1e-4) {
        assert!(close >= 59, "{close}");
    }
    random_driver_reproduces_recorded_actions(&trace);
    walker_returns_match(&trace);
}
