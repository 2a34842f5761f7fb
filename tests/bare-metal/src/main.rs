//! A bare-metal image that decodes and evaluates arbitrary bytes with dsp-runtime.
//!
//! - `#![no_std]` with our own `#[panic_handler]`: if any dependency linked std, the build fails
//!   with E0152 (duplicate `panic_impl`) naming the crate that pulled it in.
//! - The panic handler calls a function that exists nowhere: if the optimized image still has a
//!   path to a panic (an index, an unwrap, an overflow check), the link fails with an undefined
//!   reference to `dsp_runtime_reached_a_panic`.
//! - The policy bytes and observations go through `black_box`, so the optimizer must treat them
//!   as arbitrary.
#![no_std]
#![no_main]

use core::hint::black_box;
use core::panic::PanicInfo;

use dsp_runtime::Policy;

static BYTES: [u8; 512] = [0; 512];

fn run<T: dsp_runtime::Precision>(len: usize, obs_value: T) -> T {
    let bytes = black_box(&BYTES);
    let Some(bytes) = bytes.get(..len) else {
        return T::ZERO;
    };
    let Ok(policy) = Policy::<T>::decode(bytes) else {
        return T::ZERO;
    };
    let obs = [black_box(obs_value); 64];
    let mut actions = [T::ZERO; 4];
    let mut scratch = [T::ZERO; 64];
    let n_in = policy.n_inputs().min(16);
    let n_out = policy.n_outputs().min(4);
    let depth = policy.stack_depth().min(64);
    let (Some(o), Some(a), Some(s)) = (obs.get(..n_in), actions.get_mut(..n_out), scratch.get_mut(..depth)) else {
        return T::ZERO;
    };
    if policy.act(o, a, s).is_err() {
        return T::ZERO;
    }
    let fixed = policy.evaluator::<4, 1, 8>().map(|e| e.act(&[obs_value; 4])[0]).unwrap_or(T::ZERO);
    // The batched interpreter, on up to four lanes.
    let lanes = black_box(4usize).min(4);
    let mut lane_actions = [T::ZERO; 16];
    let mut lane_scratch = [T::ZERO; 256];
    let (Some(lo), Some(la), Some(ls)) =
        (obs.get(..n_in * lanes), lane_actions.get_mut(..n_out * lanes), lane_scratch.get_mut(..depth * lanes))
    else {
        return T::ZERO;
    };
    if policy.act_lanes(lanes, lo, la, ls).is_err() {
        return T::ZERO;
    }
    actions.iter().chain(lane_actions.iter()).fold(fixed, |acc, &x| acc + x)
}

#[unsafe(no_mangle)]
pub extern "C" fn Reset() -> ! {
    loop {
        let len = black_box(BYTES.len());
        black_box(run::<f32>(len, 0.5));
        black_box(run::<f64>(len, 0.5));
    }
}

unsafe extern "C" {
    fn dsp_runtime_reached_a_panic() -> !;
}

#[panic_handler]
fn panic(_: &PanicInfo) -> ! {
    // SAFETY: never called in an image that links: the symbol does not exist.
    unsafe { dsp_runtime_reached_a_panic() }
}
