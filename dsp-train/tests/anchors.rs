//! The shipped anchors load and compute what the reference computes: the recorded
//! stable-baselines predictions and float64 forward passes (`anchors/testvectors/`), and, bit
//! for bit, the anchor actions recorded in the reference traces.

use dsp_train::anchor::{AnchorScratch, MlpAnchor};
use serde::Deserialize;

#[derive(Deserialize)]
struct Vectors {
    actor_input: Vec<Vec<f64>>,
    sb_predict: Vec<Vec<f64>>,
    json_f64: Vec<Vec<f64>>,
}

fn anchor(name: &str) -> MlpAnchor {
    let path = format!("{}/anchors/{name}.json", env!("CARGO_MANIFEST_DIR"));
    MlpAnchor::from_json(&std::fs::read_to_string(&path).unwrap()).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn vectors(name: &str) -> Vectors {
    let path = format!("{}/anchors/testvectors/{name}.json", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

const ANCHORS: [&str; 6] = [
    "CartPoleContinuous-v0",
    "MountainCarContinuous-v0",
    "Pendulum-v0",
    "LunarLanderContinuous-v2",
    "BipedalWalker-v2",
    "HopperBulletEnv-v0",
];

#[test]
fn anchors_match_the_recorded_reference_actions() {
    for name in ANCHORS {
        let a = anchor(name);
        let v = vectors(name);
        let n = a.obs_dim() + usize::from(a.time_feature());
        // The recorded inputs hold the time feature where the network reads one; pass them
        // both as a dsp Bullet observation would (carrying it) and without it.
        let mut worst_f64: f64 = 0.0;
        let mut worst_sb: f64 = 0.0;
        let mut worst_lanes: f64 = 0.0;
        let mut scratch = AnchorScratch::default();
        for ((x, sb), json) in v.actor_input.iter().zip(&v.sb_predict).zip(&v.json_f64) {
            assert_eq!(x.len(), n, "{name}");
            // The test vectors' inputs already hold the time feature; recover t from it.
            let t = if a.time_feature() { ((1.0 - x[n - 1]) * 1000.0).round() as usize } else { 0 };
            let mut out = vec![0.0; a.act_dim()];
            a.act(&x[..a.obs_dim()], t, &mut out);
            let mut carried = vec![0.0; a.act_dim()];
            a.act(x, t, &mut carried);
            assert_eq!(out, carried, "{name}: the time feature from t and from the observation");
            let mut fast = vec![0.0; a.act_dim()];
            a.act_lanes(1, &x[..a.obs_dim()], t, &mut fast, &mut scratch);
            for k in 0..a.act_dim() {
                worst_f64 = worst_f64.max((out[k] - json[k]).abs());
                worst_sb = worst_sb.max((out[k] - sb[k]).abs());
                worst_lanes = worst_lanes.max((out[k] - fast[k]).abs());
            }
        }
        eprintln!(
            "{name}: max |d| vs float64 reference {worst_f64:e}, vs stable-baselines {worst_sb:e}, f32 batched vs f64 {worst_lanes:e}"
        );
        assert!(worst_f64 < 1e-12, "{name}: {worst_f64}");
        assert!(worst_sb < 1e-4, "{name}: {worst_sb}");
        assert!(worst_lanes < 1e-4, "{name}: {worst_lanes}");
    }
}

#[derive(Deserialize)]
struct Trace {
    episodes: Vec<Episode>,
}

#[derive(Deserialize)]
struct Episode {
    driver: String,
    actions: Vec<Vec<f64>>,
    obs: Vec<Vec<f64>>,
}

#[test]
fn anchors_reproduce_the_traced_anchor_actions_bit_for_bit() {
    for (trace, name) in [
        ("gym-0.15.4/CartPoleContinuous-v0", "CartPoleContinuous-v0"),
        ("gym-0.15.4/MountainCarContinuous-v0", "MountainCarContinuous-v0"),
        ("gym-0.15.4/Pendulum-v0", "Pendulum-v0"),
        ("gym-0.15.4/LunarLanderContinuous-v2", "LunarLanderContinuous-v2"),
        ("gym-0.15.4/BipedalWalker-v2", "BipedalWalker-v2"),
    ] {
        let path = format!("{}/../dsp-envs/tests/traces/{trace}.json", env!("CARGO_MANIFEST_DIR"));
        let t: Trace = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let a = anchor(name);
        let mut compared = 0;
        for ep in t.episodes.iter().filter(|e| e.driver == "anchor") {
            for (step, (obs, action)) in ep.obs.iter().zip(&ep.actions).enumerate() {
                let mut out = vec![0.0; a.act_dim()];
                a.act(obs, step, &mut out);
                assert_eq!(
                    out.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    action.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    "{trace} step {step}"
                );
                compared += 1;
            }
        }
        assert!(compared > 100, "{trace}: {compared}");
    }
}
