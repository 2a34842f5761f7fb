//! Replays the reference trajectories of the Bullet environments (`scripts/record_traces.py`,
//! committed under `tests/traces/gym-0.15.4/`) through the native ones.
//!
//! The references are pybullet_envs on pybullet 3.2.7; the native environments run Bullet 3.08
//! inside `rubullet`, on this crate's own model files. The traces hold pybullet_envs' raw
//! observations, which the `-notime` environments produce; the default ids add DSO's time
//! feature, checked separately. Every recorded step must match bit for bit: observation (the
//! hopper's foot contact included), reward, flags. One exception is measured and asserted
//! exactly: a fresh pybullet_envs hopper's first episode earns a different first reward (it
//! leaves the floor out of the mean position its initial potential is computed from), and the
//! native hopper, which reproduces every later episode, earns that of the warm episodes.
//!
//! A debug build needs rubullet compiled without debug assertions (see
//! `Simulation::touches`): `[profile.dev.package.rubullet] debug-assertions = false` in the
//! workspace's `Cargo.toml`, or `--config 'profile.dev.package.rubullet.debug-assertions=false'`.
#![cfg(feature = "bullet")]

use dsp_envs::{self as env, Env, Step};
use rubullet::{JointType, LoadModelFlags, Mode, PhysicsClient};
use serde::Deserialize;

#[derive(Deserialize)]
struct Trace {
    env: String,
    stack: String,
    initial_states: Vec<Initial>,
    episodes: Vec<Episode>,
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
    /// `"fresh"`: recorded on a new pybullet_envs environment; `"warm"`: on one already reset.
    env_history: String,
    actions: Vec<Vec<f64>>,
    obs: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

fn load(env_id: &str) -> Trace {
    let full = format!("{}/tests/traces/gym-0.15.4/{env_id}.json", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&full).unwrap_or_else(|e| panic!("{full}: {e}"));
    let trace: Trace = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{full}: {e}"));
    assert_eq!((trace.env.as_str(), trace.stack.as_str()), (env_id, "gym-0.15.4"));
    trace
}

/// The native environment that observes as the trace does: pybullet_envs' own observation.
fn make_raw(trace: &Trace) -> Box<dyn Env> {
    env::make(&format!("{}-notime", trace.env)).unwrap()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Every initial state bit for bit.
fn initial_states_match(trace: &Trace) {
    let mut env = make_raw(trace);
    let mut obs = vec![0.0; env.spec().observation_size];
    for init in &trace.initial_states {
        env.reset(init.seed, &mut obs);
        assert_eq!(bits(&obs), bits(&init.obs), "{} seed {}: {obs:?} vs {:?}", trace.env, init.seed, init.obs);
    }
    assert_eq!(trace.initial_states.len(), 7);
}

/// Whether one native step reproduced recorded step `t` of `ep`, reward aside.
fn same_step(ep: &Episode, t: usize, obs: &[f64], step: Step) -> bool {
    bits(obs) == bits(&ep.obs[t + 1]) && step.terminated == ep.terminated[t] && step.truncated == ep.truncated[t]
}

/// Replays `episodes` on one native environment, in order (so each reset follows another
/// episode, as in DSO), asserting every step bit for bit except the rewards listed in
/// `reward_exceptions` as `(episode index, step)`. Returns the steps replayed.
fn replay(trace: &Trace, episodes: &[&Episode], mut reward_exceptions: impl FnMut(usize, usize) -> bool) -> usize {
    let mut env = make_raw(trace);
    let mut obs = vec![0.0; env.spec().observation_size];
    let mut steps = 0;
    for (e, ep) in episodes.iter().enumerate() {
        let label = format!("{} seed {} ({}, {} env)", trace.env, ep.seed, ep.driver, ep.env_history);
        env.reset(ep.seed, &mut obs);
        assert_eq!(bits(&obs), bits(&ep.obs[0]), "{label}: reset");
        for (t, action) in ep.actions.iter().enumerate() {
            let step = env.step(action, &mut obs);
            let reward_matches = step.reward.to_bits() == ep.rewards[t].to_bits();
            assert!(
                same_step(ep, t, &obs, step) && (reward_matches || reward_exceptions(e, t)),
                "{label} step {t}: obs {obs:?} vs {:?}, reward {} vs {}, terminated {} vs {}, truncated {} vs {}",
                ep.obs[t + 1],
                step.reward,
                ep.rewards[t],
                step.terminated,
                ep.terminated[t],
                step.truncated,
                ep.truncated[t]
            );
            steps += 1;
        }
    }
    steps
}

#[test]
fn swingup_matches_pybullet_envs() {
    let trace = load("InvertedPendulumSwingupBulletEnv-v0");
    initial_states_match(&trace);
    let episodes: Vec<&Episode> = trace.episodes.iter().collect();
    assert!(episodes.iter().all(|ep| ep.env_history == "fresh"));
    let steps = replay(&trace, &episodes, |_, _| false);
    assert_eq!(steps, 4200);
}

#[test]
fn double_pendulum_matches_pybullet_envs() {
    let trace = load("InvertedDoublePendulumBulletEnv-v0");
    initial_states_match(&trace);
    let episodes: Vec<&Episode> = trace.episodes.iter().collect();
    let steps = replay(&trace, &episodes, |_, _| false);
    assert_eq!(steps, 3052);
    // The random and zero-action episodes end with the poles down.
    assert!(trace.episodes.iter().filter(|ep| ep.terminated.last() == Some(&true)).count() >= 2);
}

#[test]
fn hopper_matches_pybullet_envs_from_its_second_episode() {
    let trace = load("HopperBulletEnv-v0");
    initial_states_match(&trace);
    let warm: Vec<&Episode> = trace.episodes.iter().filter(|ep| ep.env_history == "warm").collect();
    let steps = replay(&trace, &warm, |_, _| false);
    assert_eq!(steps, 3055);
    // The foot touches the floor and leaves it again (observation 14, one step late).
    let contacts: usize = warm.iter().flat_map(|ep| &ep.obs).filter(|obs| obs[14] == 1.0).count();
    assert!(contacts > 500 && contacts < 2500, "{contacts}");
}

#[test]
fn hopper_differs_from_a_fresh_pybullet_envs_only_in_the_first_reward() {
    let trace = load("HopperBulletEnv-v0");
    let fresh: Vec<&Episode> = trace.episodes.iter().filter(|ep| ep.env_history == "fresh").collect();
    assert_eq!(fresh.len(), 1);
    let steps = replay(&trace, &fresh, |e, t| e == 0 && t == 0);
    assert_eq!(steps, 1000);

    // What the native hopper earns first is the warm reference's first reward.
    let warm = trace
        .episodes
        .iter()
        .find(|ep| ep.env_history == "warm" && ep.seed == fresh[0].seed && ep.driver == fresh[0].driver)
        .unwrap();
    let mut env = make_raw(&trace);
    let mut obs = vec![0.0; env.spec().observation_size];
    env.reset(warm.seed, &mut obs);
    let first = env.step(&warm.actions[0], &mut obs);
    assert_eq!(first.reward.to_bits(), warm.rewards[0].to_bits());
    // The fresh reference's first reward differs by its initial potential: the mean x of 10
    // parts instead of 11, about 1 mm, over the 0.0165 s step.
    let difference = fresh[0].rewards[0] - warm.rewards[0];
    assert!(difference.abs() > 0.01 && difference.abs() < 1.0, "{difference}");
}

/// The default ids observe as DSO's `TimeFeatureWrapper` does: pybullet_envs' observation,
/// then `1 - t/1000` (1 at the reset).
#[test]
fn time_feature_is_on_by_default_and_appends_the_remaining_fraction() {
    for (id, raw_size) in [
        ("InvertedPendulumSwingupBulletEnv-v0", 5),
        ("InvertedDoublePendulumBulletEnv-v0", 9),
        ("HopperBulletEnv-v0", 15),
    ] {
        let mut with = env::make(id).unwrap();
        let mut without = env::make(&format!("{id}-notime")).unwrap();
        assert_eq!(with.spec().observation_size, raw_size + 1, "{id}");
        assert_eq!(without.spec().observation_size, raw_size, "{id}");
        // dsp-codegen's table of built-in interfaces lists the default observation.
        assert_eq!(dsp_codegen::envs::lookup(id).map(|e| e.observation_size), Some(raw_size + 1), "{id}");

        let (mut a, mut b) = (vec![0.0; raw_size + 1], vec![0.0; raw_size]);
        with.reset(7, &mut a);
        without.reset(7, &mut b);
        assert_eq!(bits(&a[..raw_size]), bits(&b), "{id}");
        assert_eq!(a[raw_size], 1.0, "{id}");
        let action = vec![0.3; with.spec().action_size()];
        for t in 1..=1000 {
            let (s, r) = (with.step(&action, &mut a), without.step(&action, &mut b));
            assert_eq!(s, r, "{id} step {t}");
            assert_eq!(bits(&a[..raw_size]), bits(&b), "{id} step {t}");
            assert_eq!(a[raw_size], 1.0 - t as f64 / 1000.0, "{id} step {t}");
            if s.done() {
                break;
            }
        }
    }
    // Each registered id makes the environment that calls itself so.
    for registration in env::registry().iter().filter(|r| r.feature == Some("bullet")) {
        assert_eq!(registration.make().unwrap().spec().id, registration.id);
    }
    // The swing-up never terminates: its last observation's feature is 0.
    let mut env = env::make("InvertedPendulumSwingupBulletEnv-v0").unwrap();
    let mut obs = vec![0.0; 6];
    env.reset(0, &mut obs);
    let mut last = Step { reward: 0.0, terminated: false, truncated: false };
    for _ in 0..1000 {
        last = env.step(&[0.0], &mut obs);
    }
    assert!(last.truncated && !last.terminated);
    assert_eq!(obs[5], 0.0);
}

/// `return_bound` never falls below what the recorded episodes still earned.
#[test]
fn return_bounds_hold_on_the_recorded_episodes() {
    for env_id in ["InvertedPendulumSwingupBulletEnv-v0", "InvertedDoublePendulumBulletEnv-v0"] {
        let trace = load(env_id);
        let mut env = make_raw(&trace);
        let mut obs = vec![0.0; env.spec().observation_size];
        for ep in &trace.episodes {
            env.reset(ep.seed, &mut obs);
            let total: f64 = ep.rewards.iter().sum();
            let mut earned = 0.0;
            for (t, action) in ep.actions.iter().enumerate() {
                let bound = env.return_bound().unwrap();
                assert!(bound >= total - earned, "{env_id} seed {} step {t}: {bound} < {}", ep.seed, total - earned);
                earned += env.step(action, &mut obs).reward;
            }
        }
    }
    // The balanced double pendulum earns close to the per-step bound, 9.36.
    let mut env = env::make("InvertedDoublePendulumBulletEnv-v0").unwrap();
    let mut obs = vec![0.0; 10];
    env.reset(0, &mut obs);
    assert!((env.return_bound().unwrap() - 9360.0).abs() < 1e-3);
    assert_eq!(env::make("HopperBulletEnv-v0").unwrap().return_bound(), None);
}

/// Environments run in parallel threads (each its own Bullet server) exactly as alone.
#[test]
fn parallel_environments_step_as_one_does() {
    fn run(id: &str, seed: u64) -> Vec<u64> {
        let mut env = env::make(id).unwrap();
        let mut obs = vec![0.0; env.spec().observation_size];
        let mut out = Vec::new();
        for episode in 0..3 {
            env.reset(seed + episode, &mut obs);
            for t in 0..300 {
                let action: Vec<f64> =
                    (0..env.spec().action_size()).map(|i| ((t * 7 + i * 3) % 11) as f64 / 5.0 - 1.0).collect();
                let step = env.step(&action, &mut obs);
                out.extend(bits(&obs));
                out.push(step.reward.to_bits());
                if step.done() {
                    break;
                }
            }
        }
        out
    }
    let ids = ["HopperBulletEnv-v0", "InvertedPendulumSwingupBulletEnv-v0", "InvertedDoublePendulumBulletEnv-v0"];
    let alone: Vec<Vec<u64>> = ids.iter().map(|id| run(id, 3)).collect();
    let parallel: Vec<Vec<u64>> = std::thread::scope(|scope| {
        let handles: Vec<_> = ids.iter().map(|&id| scope.spawn(move || run(id, 3))).collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(alone == parallel);
    // An environment moves between threads with its server.
    let mut env = env::make("HopperBulletEnv-v0").unwrap();
    let mut obs = vec![0.0; 16];
    env.reset(3, &mut obs);
    let moved = std::thread::spawn(move || {
        env.step(&[0.0; 3], &mut obs);
        obs
    })
    .join()
    .unwrap();
    assert_eq!(moved[15], 0.999);
}

/// A link as pybullet 3.2.7 loads it from pybullet_data's model: `getDynamicsInfo`'s mass, local
/// inertia diagonal and centre of mass (in the link frame).
#[derive(Clone, Copy)]
struct ExpectedLink {
    link: usize,
    mass: f64,
    inertia: [f64; 3],
    centre: [f64; 3],
}

/// A joint as pybullet loads it: `getJointInfo`'s type and limits (lower > upper: unlimited).
struct ExpectedJoint {
    joint: usize,
    kind: JointType,
    limits: (f64, f64),
}

/// This crate's model files load the bodies that pybullet loads from the reference models: the
/// figures below are pybullet's for `pybullet_data/mjcf/*.xml`, and the same importer must give
/// them bit for bit from `models/`.
#[test]
fn model_files_load_the_reference_bodies() {
    use JointType::{Fixed, Prismatic, Revolute};
    let cart = ExpectedLink {
        link: 1,
        mass: 10.47197598009977,
        inertia: [0.06981317528125984, 0.1745329382031496, 0.1745329382031496],
        centre: [0.0; 3],
    };
    let pole_inertia = [0.217564678634353, 0.217564678634353, 0.020223927429446488];
    let models: [(&str, Vec<ExpectedLink>, Vec<ExpectedJoint>); 3] = [
        (
            "inverted_pendulum_swingup.xml",
            vec![
                cart,
                ExpectedLink {
                    link: 3,
                    mass: 5.018591545810472,
                    inertia: [0.26639019844481543, 0.26653950154827094, 0.026650811429848154],
                    centre: [0.0005000000237487257, 0.0, 0.30000001192092896],
                },
            ],
            vec![
                ExpectedJoint { joint: 0, kind: Prismatic, limits: (-1.0, 1.0) },
                ExpectedJoint { joint: 1, kind: Fixed, limits: (0.0, -1.0) },
                ExpectedJoint { joint: 2, kind: Revolute, limits: (1.0, 0.0) },
            ],
        ),
        (
            "inverted_double_pendulum.xml",
            vec![
                cart,
                ExpectedLink {
                    link: 3,
                    mass: 4.198739082051421,
                    inertia: pole_inertia,
                    centre: [0.0, 0.0, 0.30000001192092896],
                },
                ExpectedLink {
                    link: 5,
                    mass: 4.198739082051421,
                    inertia: pole_inertia,
                    centre: [0.0, 0.0, 0.30000001192092896],
                },
            ],
            vec![
                ExpectedJoint { joint: 0, kind: Prismatic, limits: (-1.0, 1.0) },
                ExpectedJoint { joint: 2, kind: Revolute, limits: (1.0, 0.0) },
                ExpectedJoint { joint: 4, kind: Revolute, limits: (1.0, 0.0) },
            ],
        ),
        (
            "hopper.xml",
            vec![
                ExpectedLink {
                    link: 3,
                    mass: 3.665192295235619,
                    inertia: [0.11264361102090639, 0.11264361102090639, 0.019792038721966075],
                    centre: [0.0, 0.0, 1.25],
                },
                ExpectedLink {
                    link: 5,
                    mass: 4.057890077863049,
                    inertia: [0.14517098787635424, 0.14517098787635424, 0.021912606783264114],
                    centre: [0.0, 0.0, 0.824999988079071],
                },
                ExpectedLink {
                    link: 7,
                    mass: 2.781356678001823,
                    inertia: [0.10689681448332983, 0.10689681448332983, 0.011867121560890273],
                    centre: [0.0, 0.0, 0.350000012665987],
                },
                ExpectedLink {
                    link: 9,
                    mass: 5.3155743502388155,
                    inertia: [0.03543716138442669, 0.17191452442281518, 0.17191452442281518],
                    centre: [0.06499999761581421, 0.0, 0.10000000149011612],
                },
            ],
            vec![
                ExpectedJoint { joint: 0, kind: Prismatic, limits: (1.0, 0.0) },
                ExpectedJoint { joint: 1, kind: Prismatic, limits: (1.0, 0.0) },
                ExpectedJoint { joint: 2, kind: Revolute, limits: (1.0, 0.0) },
                ExpectedJoint { joint: 4, kind: Revolute, limits: (-2.6179940700531006, 0.0) },
                ExpectedJoint { joint: 6, kind: Revolute, limits: (-2.6179940700531006, 0.0) },
                ExpectedJoint { joint: 8, kind: Revolute, limits: (-0.7853981852531433, 0.7853981852531433) },
            ],
        ),
    ];
    let joint_counts = [4, 6, 10];
    for ((file, links, joints), joint_count) in models.iter().zip(joint_counts) {
        let mut client = PhysicsClient::connect(Mode::Direct).unwrap();
        let path = format!("{}/models/{file}", env!("CARGO_MANIFEST_DIR"));
        let flags =
            LoadModelFlags::URDF_USE_SELF_COLLISION | LoadModelFlags::URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS;
        let robot = *client.load_mjcf(&path, flags).unwrap().last().unwrap();
        assert_eq!(client.get_num_joints(robot), joint_count, "{file}");
        for expected in links {
            let info = client.get_dynamics_info(robot, expected.link).unwrap();
            let inertia: [f64; 3] = info.local_inertia_diagonal.into();
            let centre: [f64; 3] = info.local_inertial_pose.translation.vector.into();
            assert_eq!(
                (bits(&[info.mass]), bits(&inertia), bits(&centre)),
                (bits(&[expected.mass]), bits(&expected.inertia), bits(&expected.centre)),
                "{file} link {}: mass {}, inertia {inertia:?}, centre {centre:?}",
                expected.link,
                info.mass
            );
        }
        for expected in joints {
            let info = client.get_joint_info(robot, expected.joint);
            assert_eq!(info.joint_type, expected.kind, "{file} joint {}", expected.joint);
            assert_eq!(
                (info.joint_lower_limit, info.joint_upper_limit),
                expected.limits,
                "{file} joint {}",
                expected.joint
            );
        }
    }
}
