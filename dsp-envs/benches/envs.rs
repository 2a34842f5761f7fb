//! Environment steps per second on one core, for every environment this build has.
//! Run with `cargo bench -p dsp-envs --bench envs` (add `--features box2d` for the Box2D ones,
//! `--features bullet` for the Bullet ones).
//!
//! Random actions from a fixed stream, resets included, cycling over ten seeds as a training run
//! does (its ten training episodes); the reference Python figures in the environment notes were
//! measured with resets but without reseeding each episode.

use std::hint::black_box;
use std::time::Instant;

use dsp_envs as env;

/// Reference Python figures (1 core; Gymnasium/gym `env.unwrapped` with pre-sampled actions).
fn python_reference(id: &str) -> &'static str {
    match id {
        "Pendulum-v0" => "74 k",
        "Pendulum-v1" => "103 k",
        "gymnasium-1:MountainCarContinuous-v0" => "512 k",
        "LunarLanderContinuous-v2" => "4.1 k",
        "LunarLanderContinuous-v3" => "30.1 k",
        "BipedalWalker-v2" => "7.6 k",
        "BipedalWalker-v3" => "7.7 k",
        // pybullet_envs unwrapped, so without DSO's time feature (which costs one division).
        "InvertedPendulumSwingupBulletEnv-v0" | "InvertedPendulumSwingupBulletEnv-v0-notime" => "40.7 k",
        "InvertedDoublePendulumBulletEnv-v0" | "InvertedDoublePendulumBulletEnv-v0-notime" => "30.1 k",
        "HopperBulletEnv-v0" | "HopperBulletEnv-v0-notime" => "4.25 k",
        _ => "-",
    }
}

fn main() {
    let budget = std::env::args().skip(1).find_map(|a| a.parse::<f64>().ok()).unwrap_or(1.0);
    println!("{:<44} {:>14} {:>14}", "environment", "steps/s", "Python");
    for registration in env::registry() {
        let Some(mut e) = registration.make() else {
            println!(
                "{:<44} {:>14}",
                registration.qualified_id(),
                format!("(needs --features {})", registration.feature.unwrap_or("?"))
            );
            continue;
        };
        let spec = e.spec().clone();
        let mut obs = vec![0.0; spec.observation_size];
        let mut action = vec![0.0; spec.action_size()];
        let mut x: u64 = 0x2545_f491_4f6c_dd1d;
        let mut steps: u64 = 0;
        let mut seed = 0;
        let start = Instant::now();
        e.reset(seed, &mut obs);
        while start.elapsed().as_secs_f64() < budget {
            for _ in 0..256 {
                for (a, &(lo, hi)) in action.iter_mut().zip(&spec.action_bounds) {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    *a = lo + (hi - lo) * ((x >> 11) as f64 / (1u64 << 53) as f64);
                }
                let s = e.step(&action, &mut obs);
                steps += 1;
                if s.done() {
                    seed = (seed + 1) % 10;
                    e.reset(seed, &mut obs);
                }
            }
        }
        black_box(&obs);
        let rate = steps as f64 / start.elapsed().as_secs_f64();
        let shown = if rate >= 1e6 { format!("{:.1} M", rate / 1e6) } else { format!("{:.1} k", rate / 1e3) };
        println!(
            "{:<44} {:>14} {:>14}",
            registration.qualified_id(),
            shown,
            python_reference(&registration.qualified_id())
        );
    }
}
