//! The fuzzing oracles: each takes arbitrary bytes and panics if an invariant breaks.
//!
//! - [`decode`]: no bytes make the decoder panic; an accepted policy acts finitely and within
//!   its bounds on any observation, through every evaluation path, and re-encodes to itself.
//! - [`differential`]: for an arbitrary well-formed policy and observations, every path that
//!   computes actions (the runtime's scalar `act`, its batched `act_lanes` that scores rewards
//!   during training, the trainer's `RuntimeController` that scores held-out episodes,
//!   codegen's encoder) agrees bit for bit, in f32 and in f64; encoding then decoding returns
//!   the same policy.
//! - [`policy_json`]: no text makes the policy.json or infix parsers panic; whatever parses
//!   prints and parses back to the same thing.

use arbitrary::Unstructured;
use dsp_codegen::{FloatType, PolicyFile};
use dsp_runtime::{Policy, PolicyParts, Precision, Token, crc32};
use dsp_train::rollout::{Controller, RuntimeController};

use crate::generate;

/// Observation values that exercise the action rule.
const PROBES: [f64; 9] = [0.0, -0.0, 1.0, -2.5, 1e-300, 1e300, f64::NAN, f64::INFINITY, f64::NEG_INFINITY];

/// Decodes `bytes`, and a variant whose length field and checksum are repaired so that the
/// structural checks behind the checksum are exercised too.
pub fn decode(bytes: &[u8]) {
    decode_one::<f32>(bytes);
    decode_one::<f64>(bytes);
    if bytes.len() >= 20 {
        let mut sealed = bytes.to_vec();
        let n = sealed.len();
        sealed[12..16].copy_from_slice(&(n as u32).to_le_bytes());
        let crc = crc32(&sealed[..n - 4]);
        sealed[n - 4..].copy_from_slice(&crc.to_le_bytes());
        decode_one::<f32>(&sealed);
        decode_one::<f64>(&sealed);
    }
}

fn decode_one<T: Precision>(bytes: &[u8]) {
    let Ok(policy) = Policy::<T>::decode(bytes) else { return };
    let (n_in, n_out) = (policy.n_inputs(), policy.n_outputs());
    let mut scratch = vec![T::ZERO; policy.stack_depth()];
    let mut act = vec![T::ZERO; n_out];
    let lanes = PROBES.len();
    let obs: Vec<T> = (0..lanes * n_in).map(|i| T::from_f64(PROBES[(i + i / n_in.max(1)) % PROBES.len()])).collect();
    let mut lane_act = vec![T::ZERO; lanes * n_out];
    let mut lane_scratch = vec![T::ZERO; policy.stack_depth() * lanes];
    policy.act_lanes(lanes, &obs, &mut lane_act, &mut lane_scratch).expect("sizes from the policy");
    for lane in 0..lanes {
        let o = &obs[lane * n_in..(lane + 1) * n_in];
        policy.act(o, &mut act, &mut scratch).expect("sizes from the policy");
        for (k, (&a, &b)) in act.iter().zip(&lane_act[lane * n_out..(lane + 1) * n_out]).enumerate() {
            let (lo, hi) = policy.bounds(k).expect("bounds of every output");
            assert!(
                a.is_finite() && a >= lo && a <= hi,
                "action {k} = {:?} outside [{:?}, {:?}]",
                a.to_f64(),
                lo.to_f64(),
                hi.to_f64()
            );
            assert_eq!(a.to_f64().to_bits(), b.to_f64().to_bits(), "scalar and batched disagree");
        }
    }
    // Re-encoding the decoded policy gives the same bytes.
    let programs: Vec<Vec<Token>> = policy
        .programs()
        .map(|p| {
            let mut t: Vec<Token> = p.tokens_reversed().collect();
            t.reverse();
            t
        })
        .collect();
    let refs: Vec<&[Token]> = programs.iter().map(Vec::as_slice).collect();
    let bounds: Vec<(T, T)> = (0..n_out).map(|k| policy.bounds(k).expect("bounds")).collect();
    let consts: Vec<T> = (0..policy.n_consts()).map(|k| policy.constant(k).expect("constant")).collect();
    let parts = PolicyParts { n_inputs: n_in, bounds: &bounds, consts: &consts, programs: &refs };
    let mut again = vec![0; parts.encoded_len().expect("a decoded policy encodes")];
    parts.encode(&mut again).expect("a decoded policy encodes");
    assert_eq!(again, bytes, "decode then encode changed the bytes");
}

/// A well-formed policy and observations from `data`; every evaluation path must agree.
pub fn differential(data: &[u8]) {
    let mut u = Unstructured::new(data);
    let Ok(policy) = generate::policy(&mut u) else { return };
    let observations: Vec<Vec<f64>> =
        (0..8).map_while(|_| generate::observation(&mut u, policy.observation_size).ok()).collect();
    if observations.is_empty() {
        return;
    }
    agree::<f32>(&policy, &observations);
    agree::<f64>(&policy, &observations);
}

fn agree<T: Precision>(policy: &PolicyFile, observations: &[Vec<f64>]) {
    let float = if T::WIDTH == 4 { FloatType::F32 } else { FloatType::F64 };
    let Ok(bytes) = (if T::WIDTH == 4 { policy.to_bytecode::<f32>() } else { policy.to_bytecode::<f64>() }) else {
        // Only a constant or bound that overflows f32 makes a policy unencodable, and then every
        // backend refuses it.
        assert!(dsp_codegen::check_representable(policy, float).is_err());
        return;
    };
    let decoded = Policy::<T>::decode(&bytes).expect("encoder output decodes");
    // The decoded policy is the one encoded: same bounds, constants and programs.
    let parts = policy.runtime_parts();
    assert_eq!(decoded.n_outputs(), parts.programs.len());
    for (k, p) in decoded.programs().enumerate() {
        let mut t: Vec<Token> = p.tokens_reversed().collect();
        t.reverse();
        assert_eq!(t, parts.programs[k], "program {k} changed through the bytecode");
        let (lo, hi) = decoded.bounds(k).expect("bounds");
        assert_eq!(
            (lo.to_f64().to_bits(), hi.to_f64().to_bits()),
            (T::from_f64(parts.bounds[k].0).to_f64().to_bits(), T::from_f64(parts.bounds[k].1).to_f64().to_bits())
        );
    }
    for (i, &c) in parts.consts.iter().enumerate() {
        assert_eq!(decoded.constant(i).map(|v| v.to_f64().to_bits()), Some(T::from_f64(c).to_f64().to_bits()));
    }

    let (n_in, n_out) = (policy.observation_size, policy.action_bounds.len());
    let lanes = observations.len();
    let obs_t: Vec<T> = observations.iter().flatten().map(|&v| T::from_f64(v)).collect();
    let mut batched = vec![T::ZERO; lanes * n_out];
    let mut scratch = vec![T::ZERO; decoded.stack_depth() * lanes];
    decoded.act_lanes(lanes, &obs_t, &mut batched, &mut scratch).expect("sizes");
    let mut controller = RuntimeController::new(decoded);
    let mut scalar = vec![T::ZERO; n_out];
    let mut single = vec![T::ZERO; decoded.stack_depth()];
    let mut trainer = vec![0.0; n_out];
    for (lane, o) in observations.iter().enumerate() {
        decoded.act(&obs_t[lane * n_in..(lane + 1) * n_in], &mut scalar, &mut single).expect("sizes");
        controller.act(o, 0, &mut trainer);
        for k in 0..n_out {
            let want = scalar[k].to_f64().to_bits();
            assert_eq!(batched[lane * n_out + k].to_f64().to_bits(), want, "act_lanes vs act, action {k} at {o:?}");
            assert_eq!(trainer[k].to_bits(), want, "trainer's controller vs act, action {k} at {o:?}");
            let (lo, hi) = policy.action_bounds[k];
            let v = scalar[k].to_f64();
            assert!(v.is_finite() && v >= T::from_f64(lo).to_f64() && v <= T::from_f64(hi).to_f64());
        }
    }
}

/// Arbitrary text through policy.json's and the infix syntax's parsers.
pub fn policy_json(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(policy) = PolicyFile::from_json(text) {
        let written = policy.to_json();
        let again = PolicyFile::from_json(&written)
            .unwrap_or_else(|e| panic!("written policy.json does not read back: {e}\n{written}"));
        assert_eq!(again, policy, "policy.json round trip changed the policy");
    }
    for n_inputs in [1, 3, 8] {
        if let Ok(expr) = dsp_codegen::infix::parse(text, n_inputs) {
            let printed = dsp_codegen::infix::print(&expr);
            let again = dsp_codegen::infix::parse(&printed, n_inputs)
                .unwrap_or_else(|e| panic!("{printed:?} does not parse: {e}"));
            assert_eq!(again, expr, "{text:?} printed as {printed:?} parses differently");
        }
    }
}

/// A policy's printed forms must read back as itself: infix, prefix strings and policy.json,
/// for arbitrary well-formed policies (the generator's, not only what a parser accepts).
pub fn printing(data: &[u8]) {
    let mut u = Unstructured::new(data);
    let Ok(policy) = generate::policy(&mut u) else { return };
    for e in &policy.actions {
        let printed = dsp_codegen::infix::print(e);
        let parsed = dsp_codegen::infix::parse(&printed, policy.observation_size)
            .unwrap_or_else(|err| panic!("{printed:?}: {err}"));
        assert_eq!(&parsed, e, "{printed:?}");
    }
    let again = PolicyFile::from_json(&policy.to_json()).expect("written policy.json reads back");
    assert_eq!(again, policy);
}
