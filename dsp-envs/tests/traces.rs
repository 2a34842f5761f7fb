//! Replays the reference trajectories recorded from the real Python environments
//! (`scripts/record_traces.py`, committed under `tests/traces/`) through the native ones.
//!
//! Classic control must match at every step, bit for bit: observation, reward and flags.

use dsp_envs::{self as env, Env};
use serde::Deserialize;

#[derive(Deserialize)]
#[allow(dead_code)]
struct Trace {
    env: String,
    stack: String,
    initial_states: Vec<Initial>,
    episodes: Vec<Episode>,
    #[serde(default)]
    returns: Vec<Returns>,
}

#[derive(Deserialize)]
#[allow(dead_code)]
struct Initial {
    seed: u64,
    obs: Vec<f64>,
    #[serde(default)]
    state: Option<Vec<f64>>,
}

#[derive(Deserialize)]
#[allow(dead_code)]
struct Episode {
    seed: u64,
    driver: String,
    actions: Vec<Vec<f64>>,
    obs: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

/// A `returns` block of a trace: full episodes for seeds `first_seed ..` (one per entry), driven
/// by `driver`; a return is the f64 sum of the step rewards in step order.
#[derive(Deserialize)]
#[allow(dead_code)]
pub struct Returns {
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

/// Steps, and the first mismatch of each episode as text.
fn replay(trace: &Trace, steps_limit: Option<usize>) -> (usize, Vec<String>) {
    let mut env = make(trace);
    let mut obs = vec![0.0; env.spec().observation_size];
    let mut steps = 0;
    let mut mismatches = Vec::new();
    for ep in &trace.episodes {
        env.reset(ep.seed, &mut obs);
        let label = format!("{} {} seed {} ({})", trace.stack, trace.env, ep.seed, ep.driver);
        if bits(&obs) != bits(&ep.obs[0]) {
            mismatches.push(format!("{label}: reset obs {obs:?} != {:?}", ep.obs[0]));
            continue;
        }
        let n = steps_limit.map_or(ep.actions.len(), |l| l.min(ep.actions.len()));
        for t in 0..n {
            let s = env.step(&ep.actions[t], &mut obs);
            steps += 1;
            let want = &ep.obs[t + 1];
            if bits(&obs) != bits(want)
                || s.reward.to_bits() != ep.rewards[t].to_bits()
                || s.terminated != ep.terminated[t]
                || s.truncated != ep.truncated[t]
            {
                mismatches.push(format!(
                    "{label} step {t}: obs {obs:?} vs {want:?}, reward {} vs {}, terminated {} vs {}, truncated {} vs {}",
                    s.reward, ep.rewards[t], s.terminated, ep.terminated[t], s.truncated, ep.truncated[t]
                ));
                break;
            }
        }
    }
    (steps, mismatches)
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn initial_states_match(trace: &Trace) {
    let mut env = make(trace);
    let mut obs = vec![0.0; env.spec().observation_size];
    for init in &trace.initial_states {
        env.reset(init.seed, &mut obs);
        assert_eq!(
            bits(&obs),
            bits(&init.obs),
            "{} {} seed {}: {obs:?} vs {:?}",
            trace.stack,
            trace.env,
            init.seed,
            init.obs
        );
    }
    assert!(trace.initial_states.len() >= 7);
}

macro_rules! exact_trace_test {
    ($name:ident, $path:literal) => {
        #[test]
        fn $name() {
            let trace = load($path);
            initial_states_match(&trace);
            let (steps, mismatches) = replay(&trace, None);
            assert!(mismatches.is_empty(), "{steps} steps replayed; mismatches:\n{}", mismatches.join("\n"));
            assert!(steps > 500, "{steps}");
        }
    };
}

exact_trace_test!(cartpole_continuous_v0_matches_dso, "gym-0.15.4/CartPoleContinuous-v0.json");
exact_trace_test!(mountain_car_v0_matches_gym_0_15_4, "gym-0.15.4/MountainCarContinuous-v0.json");
exact_trace_test!(mountain_car_v0_matches_gymnasium, "gymnasium-1/MountainCarContinuous-v0.json");
exact_trace_test!(pendulum_v0_matches_gym_0_15_4, "gym-0.15.4/Pendulum-v0.json");
exact_trace_test!(pendulum_v1_matches_gymnasium, "gymnasium-1/Pendulum-v1.json");
