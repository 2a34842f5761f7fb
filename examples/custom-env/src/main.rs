//! dsp on an environment of your own, start to finish: define the environment, search for a
//! symbolic policy, check it on held-out seeds, and emit it as C.
//!
//! The environment is a mass on a spring with friction, pushed by a bounded force: regulate the
//! position to zero quickly without wasting force. `cargo run --release -p custom-env` prints the
//! formula found, its held-out return next to a hand-tuned PD controller's, the policy run from
//! its bytecode, and the C code.

use dsp_codegen::{COptions, FloatType, Name, PolicyFile, emit_c};
use dsp_train::config::SearchConfig;
use dsp_train::env::{Env, EnvSpec, ObsPrecision, Registration, Step};
use dsp_train::evaluate::evaluate;
use dsp_train::search::Search;
use dsp_train::search::run::Silent;

const DT: f64 = 0.05;
const STEPS: usize = 200;
const STIFFNESS: f64 = 2.0;
const FRICTION: f64 = 0.1;

/// Position and velocity of the mass, integrated with semi-implicit Euler.
struct SpringMass {
    spec: EnvSpec,
    x: f64,
    v: f64,
    t: usize,
}

impl SpringMass {
    fn new() -> SpringMass {
        SpringMass {
            spec: EnvSpec {
                id: "SpringMass-v0",
                reference: None,
                observation_size: 2,
                action_bounds: vec![(-1.0, 1.0)],
                max_episode_steps: STEPS,
                observation_precision: ObsPrecision::F64,
                // The reward's range per episode, for the trainer's reward scaling.
                reward_scale: (-(STEPS as f64) * 5.0, 0.0),
                summary: "regulate a mass on a spring to the origin",
            },
            x: 0.0,
            v: 0.0,
            t: 0,
        }
    }
}

/// A start state in [-1, 1] x [-1, 1] from the seed (splitmix64): any deterministic function of
/// the seed will do, as long as `reset` depends on nothing else.
fn start(seed: u64) -> (f64, f64) {
    let mut z = seed;
    let mut uniform = || {
        z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut v = z;
        v = (v ^ (v >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        v = (v ^ (v >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        v ^= v >> 31;
        (v >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    (uniform(), uniform())
}

impl Env for SpringMass {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        (self.x, self.v) = start(seed);
        self.t = 0;
        obs.copy_from_slice(&[self.x, self.v]);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        let force = action[0].clamp(-1.0, 1.0);
        self.v += DT * (force - STIFFNESS * self.x - FRICTION * self.v);
        self.x += DT * self.v;
        self.t += 1;
        obs.copy_from_slice(&[self.x, self.v]);
        let reward = -(self.x * self.x + 0.1 * self.v * self.v + 0.01 * force * force);
        Step { reward, terminated: false, truncated: self.t >= STEPS }
    }

    // The reward is never positive: no episode can gain anything from here on. With a bound,
    // the search stops scoring candidates that can no longer reach the batch's top quantile.
    fn return_bound(&self) -> Option<f64> {
        Some(0.0)
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let registration = Registration::custom("SpringMass-v0", || Box::new(SpringMass::new()));

    // The paper's defaults, with a budget that takes seconds: this problem is small.
    let mut config = SearchConfig { budget: 20_000, restarts: 2, ..SearchConfig::default() };
    config.library.ops = ["add", "sub", "mul", "div", "sin", "cos"].iter().map(|s| s.to_string()).collect();
    config.evaluation.episodes = 200;

    let search = Search::single(registration, config)?;
    let mut states = search.initial_states();
    search.run(&mut states, &Silent);
    let finished = search.finish(&states)?;
    let policy = finished.policy;
    println!("a = {}", policy.formulas()[0]);
    println!(
        "held-out return over {} episodes: {:.3} (std {:.3})",
        finished.heldout_after.episodes, finished.heldout_after.mean, finished.heldout_after.std
    );

    // A hand-tuned PD controller for comparison, evaluated the same way.
    let pd = dsp_codegen::infix::parse("-3*s1 - 2*s2", 2)?;
    let pd = PolicyFile::new(Some("SpringMass-v0".into()), 2, vec![(-1.0, 1.0)], vec![pd])?;
    let stats = evaluate(&pd, &registration, 0, 200, FloatType::F64)?;
    println!("PD controller a = -3*s1 - 2*s2: {:.3} (std {:.3})", stats.mean, stats.std);

    // Run it from Rust as a firmware would: bytecode, validated once, then evaluated in f32.
    let bytes = policy.to_bytecode::<f32>()?;
    let runtime = dsp_runtime::Policy::<f32>::decode(&bytes)?;
    let mut action = [0.0f32];
    let mut scratch = vec![0.0f32; runtime.stack_depth()];
    runtime.act(&[0.5, -0.2], &mut action, &mut scratch)?;
    println!("{} bytes of bytecode; at (x, v) = (0.5, -0.2) the force is {}", bytes.len(), action[0]);

    let c = emit_c(
        &policy,
        &COptions { name: Name::new("spring")?, float: FloatType::F32, single_header: true, ..COptions::default() },
    )?;
    println!("\n/* {} */\n{}", c.header_name, c.header);
    Ok(())
}
