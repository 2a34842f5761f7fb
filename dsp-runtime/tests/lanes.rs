//! The batched interpreter computes, lane by lane, exactly what the scalar one computes.

use dsp_runtime::{Op, Policy, PolicyParts, Precision, SizeError, Token};

fn programs() -> Vec<Vec<Token>> {
    use Op::*;
    use Token::{Const as C, Input as S};
    let op = Token::Op;
    vec![
        vec![op(Add), op(Mul), C(0), S(2), S(3)],
        vec![op(Sub), op(Mul), C(1), S(1), op(Div), op(Add), op(Mul), C(2), S(1), op(Mul), C(3), S(2), S(0)],
        vec![op(Log), op(Exp), op(Sin), op(Sqrt), op(Abs), op(Neg), op(Square), op(Tanh), op(Cos), S(0)],
        vec![S(3)],
    ]
}

fn check<T: Precision>() {
    let programs = programs();
    let refs: Vec<&[Token]> = programs.iter().map(Vec::as_slice).collect();
    let consts: Vec<T> = [10.0, -2.0, 8.0, 2.0].map(T::from_f64).to_vec();
    let bounds = vec![(T::from_f64(-3.0), T::from_f64(3.0)); refs.len()];
    let parts = PolicyParts { n_inputs: 4, bounds: &bounds, consts: &consts, programs: &refs };
    let mut bytes = vec![0; parts.encoded_len().unwrap()];
    parts.encode(&mut bytes).unwrap();
    let policy = Policy::<T>::decode(&bytes).unwrap();
    let specials = [0.0, -0.0, 1.0, -1.5, 0.25, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e-300, 7.0, -0.3];
    let lanes = 13;
    let obs: Vec<T> = (0..lanes * 4).map(|i| T::from_f64(specials[(i * 7 + i / 4) % specials.len()])).collect();
    let mut batched = vec![T::ZERO; lanes * refs.len()];
    let mut scratch = vec![T::ZERO; policy.stack_depth() * lanes];
    policy.act_lanes(lanes, &obs, &mut batched, &mut scratch).unwrap();
    let mut one = vec![T::ZERO; refs.len()];
    let mut s1 = vec![T::ZERO; policy.stack_depth()];
    for lane in 0..lanes {
        policy.act(&obs[lane * 4..(lane + 1) * 4], &mut one, &mut s1).unwrap();
        let want: Vec<u64> = one.iter().map(|v| v.to_f64().to_bits()).collect();
        let got: Vec<u64> =
            batched[lane * refs.len()..(lane + 1) * refs.len()].iter().map(|v| v.to_f64().to_bits()).collect();
        assert_eq!(got, want, "lane {lane}");
    }
    assert_eq!(
        policy.act_lanes(lanes, &obs, &mut batched, &mut scratch[..3]),
        Err(SizeError::Scratch { needed: policy.stack_depth() * lanes, got: 3 })
    );
    assert_eq!(
        policy.act_lanes(lanes, &obs[1..], &mut batched, &mut scratch),
        Err(SizeError::Inputs { expected: 52, got: 51 })
    );
}

#[test]
fn lanes_match_the_scalar_interpreter_f32() {
    check::<f32>();
}

#[test]
fn lanes_match_the_scalar_interpreter_f64() {
    check::<f64>();
}
