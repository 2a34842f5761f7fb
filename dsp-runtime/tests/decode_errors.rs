//! Every class of bad bytecode is an error naming its byte offset, and no bytes make the decoder
//! panic.

use dsp_runtime::{
    DecodeErrorKind as K, EncodeError, Op, Policy, PolicyParts, ProgramErrorKind, SizeError, Token, crc32,
};

const PROGRAM: [Token; 5] = [Token::Op(Op::Add), Token::Op(Op::Mul), Token::Const(0), Token::Input(2), Token::Input(3)];

/// The worked example of docs/bytecode.md: 43 bytes, code at 30..39.
fn valid() -> Vec<u8> {
    let parts = PolicyParts { n_inputs: 4, bounds: &[(-1.0f32, 1.0)], consts: &[10.0], programs: &[&PROGRAM] };
    let mut bytes = vec![0; parts.encoded_len().unwrap()];
    parts.encode(&mut bytes).unwrap();
    bytes
}

/// Rewrites the checksum so that a deliberate change reaches the structural checks.
fn reseal(mut bytes: Vec<u8>) -> Vec<u8> {
    let n = bytes.len() - 4;
    let crc = crc32(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
    bytes
}

fn error(bytes: &[u8]) -> (usize, K, String) {
    let e = Policy::<f32>::decode(bytes).unwrap_err();
    (e.offset, e.kind, e.to_string())
}

#[test]
fn truncated_input() {
    assert_eq!(error(&[]), (0, K::Truncated { needed: 20 }, "byte 0: truncated: 20 bytes needed".into()));
    let v = valid();
    assert_eq!(error(&v[..42]).1, K::Truncated { needed: 43 });
    assert_eq!(error(&v[..42]).0, 42);
}

#[test]
fn bad_magic_and_version() {
    let mut v = valid();
    v[0] = b'X';
    assert_eq!(error(&v), (0, K::BadMagic, "byte 0: not dsp bytecode (bad magic)".into()));
    let mut v = valid();
    v[4] = 2;
    assert_eq!(error(&v), (4, K::UnsupportedVersion { version: 2 }, "byte 4: unsupported format version 2".into()));
}

#[test]
fn trailing_bytes_and_checksum() {
    let mut v = valid();
    v.push(0);
    assert_eq!(error(&v).0, 43);
    assert_eq!(error(&v).1, K::TrailingBytes { declared: 43 });
    let mut v = valid();
    v[24] ^= 1; // a constant bit
    let (offset, kind, message) = error(&v);
    assert_eq!(offset, 39);
    assert!(matches!(kind, K::BadChecksum { stored: 0x1728_9e3d, .. }), "{kind:?}");
    assert!(message.starts_with("byte 39: checksum mismatch (stored 0x17289e3d"), "{message}");
}

#[test]
fn precision() {
    let v = valid();
    assert_eq!(Policy::<f64>::decode(&v).unwrap_err().kind, K::PrecisionMismatch { stored: 4, requested: 8 });
    assert_eq!(Policy::<f64>::decode(&v).unwrap_err().to_string(), "byte 5: bytecode is f32 but f64 was requested");
    let mut v = valid();
    v[5] = 2;
    assert_eq!(error(&reseal(v)), (5, K::UnknownPrecision { width: 2 }, "byte 5: unknown precision byte 2".into()));
}

#[test]
fn bad_counts_bounds_and_constants() {
    let mut v = valid();
    v[7] = 0;
    assert_eq!(error(&reseal(v)).1, K::BadCount);
    let mut v = valid();
    v[16..20].copy_from_slice(&2.0f32.to_le_bytes()); // low 2 > high 1
    assert_eq!(error(&reseal(v)).0, 16);
    let mut v = valid();
    v[24..28].copy_from_slice(&f32::NAN.to_le_bytes());
    assert_eq!(error(&reseal(v)), (24, K::NonFiniteConst { index: 0 }, "byte 24: constant 0 is not finite".into()));
    let mut v = valid();
    v[8] = 9; // 9 constants would run into the checksum
    assert!(matches!(error(&reseal(v)).1, K::Truncated { .. }));
}

#[test]
fn bad_code() {
    let mut v = valid();
    v[37] = 0x7f;
    assert_eq!(error(&reseal(v)), (37, K::UnknownOpcode { opcode: 0x7f }, "byte 37: unknown opcode 0x7f".into()));
    let mut v = valid();
    v[31] = 4; // s5 in a 4-input policy
    assert_eq!(error(&reseal(v)), (30, K::InputOutOfRange { index: 4 }, "byte 30: input s5 does not exist".into()));
    let mut v = valid();
    v[35] = 1; // constant 1 of a 1-constant pool
    assert_eq!(error(&reseal(v)).1, K::ConstOutOfRange { index: 1 });
    let mut v = valid();
    v[32] = 0x05; // push s3 becomes `sin exp`: s4, sin, exp, 10, mul leaves one value for the add
    v[33] = 0x07;
    let (offset, kind, _) = error(&reseal(v));
    assert_eq!((offset, kind), (38, K::StackUnderflow));
    let mut v = valid();
    v[38] = 0x05; // `add` becomes `sin`: two values are left
    assert_eq!(
        error(&reseal(v)),
        (39, K::Unbalanced { values: 2 }, "byte 39: program leaves 2 values instead of 1".into())
    );
    let mut v = valid();
    v[10] = 2; // declared depth 2, the program needs 3
    assert_eq!(error(&reseal(v)).1, K::StackOverflow { declared: 2 });
    let mut v = valid();
    v[10] = 4;
    assert_eq!(
        error(&reseal(v)),
        (10, K::DepthMismatch { declared: 4, actual: 3 }, "byte 10: declared stack depth 4, programs need 3".into())
    );
}

#[test]
fn encoder_rejects_what_the_decoder_would() {
    let enc = |parts: PolicyParts<'_, f64>| parts.encoded_len().unwrap_err();
    let p: &[Token] = &PROGRAM;
    let base = PolicyParts { n_inputs: 4, bounds: &[(-1.0, 1.0)], consts: &[10.0], programs: &[p] };
    assert_eq!(enc(PolicyParts { consts: &[f64::INFINITY], ..base }), EncodeError::NonFiniteConst { index: 0 });
    assert_eq!(enc(PolicyParts { bounds: &[(1.0, -1.0)], ..base }), EncodeError::BadBounds { output: 0 });
    assert_eq!(enc(PolicyParts { bounds: &[], ..base }), EncodeError::BoundsCount { bounds: 0, outputs: 1 });
    assert_eq!(enc(PolicyParts { programs: &[], bounds: &[], ..base }), EncodeError::OutputCount { outputs: 0 });
    let e = enc(PolicyParts { n_inputs: 3, ..base });
    assert_eq!(e.to_string(), "output 0: token 4: input s4 does not exist");
    let short: &[Token] = &PROGRAM[..4];
    match enc(PolicyParts { programs: &[short], ..base }) {
        EncodeError::Program { error, .. } => {
            assert_eq!(error.kind, ProgramErrorKind::Incomplete { missing: 1 })
        }
        other => panic!("{other:?}"),
    }
    let mut small = [0u8; 10];
    assert_eq!(base.encode(&mut small), Err(EncodeError::BufferTooSmall { needed: 55 }));
}

#[test]
fn wrong_buffer_sizes_are_errors() {
    let v = valid();
    let policy = Policy::<f32>::decode(&v).unwrap();
    let mut act = [0.0];
    let mut scratch = [0.0; 3];
    assert_eq!(policy.act(&[0.0; 3], &mut act, &mut scratch), Err(SizeError::Inputs { expected: 4, got: 3 }));
    assert_eq!(policy.act(&[0.0; 4], &mut act, &mut scratch[..2]), Err(SizeError::Scratch { needed: 3, got: 2 }));
    assert!(policy.evaluator::<4, 2, 3>().is_err());
}

/// xorshift64*: a fixed stream so that failures reproduce.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
}

fn accepted_policies_act_finite_and_in_bounds(bytes: &[u8]) {
    if let Ok(policy) = Policy::<f32>::decode(bytes) {
        let mut scratch = vec![0.0; policy.stack_depth()];
        let mut act = vec![0.0; policy.n_outputs()];
        for obs_value in [0.0, -0.0, 1.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e-45] {
            let obs = vec![obs_value; policy.n_inputs()];
            policy.act(&obs, &mut act, &mut scratch).unwrap();
            for (i, a) in act.iter().enumerate() {
                let (lo, hi) = policy.bounds(i).unwrap();
                assert!(a.is_finite() && *a >= lo && *a <= hi);
            }
        }
    }
}

#[test]
fn every_single_byte_corruption_is_handled() {
    let v = valid();
    let mut accepted = 0;
    for at in 0..v.len() {
        for value in 0..=255u8 {
            for sealed in [false, true] {
                let mut w = v.clone();
                w[at] = value;
                let w = if sealed { reseal(w) } else { w };
                accepted += usize::from(Policy::<f32>::decode(&w).is_ok());
                accepted_policies_act_finite_and_in_bounds(&w);
            }
        }
    }
    // Unsealed corruptions are all caught by the checksum (except at the checksum's own bytes,
    // where only the original value passes).
    assert!(accepted > 0);
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = Rng(0x5eed);
    let v = valid();
    for _ in 0..20_000 {
        let len = (rng.next() % 64) as usize;
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        if rng.next() % 2 == 0 && bytes.len() >= 20 {
            bytes[..16].copy_from_slice(&v[..16]);
            let n = bytes.len();
            bytes[12..16].copy_from_slice(&(n as u32).to_le_bytes());
            bytes = reseal(bytes);
        }
        accepted_policies_act_finite_and_in_bounds(&bytes);
    }
}
