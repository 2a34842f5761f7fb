//! A trained dsp policy running on a Cortex-M4F.
//!
//! The policy is carried two ways: as bytecode in flash, decoded and validated once at start,
//! and as Rust that dsp-codegen generated in `build.rs`. The firmware prints both forms' action
//! bits at fixed observations, then runs the bytecode policy in closed loop with a cart-pole
//! plant and prints the episode, all over semihosting; the host test compares every bit with
//! the host runtime's f32 results.
#![no_std]
#![no_main]

mod plant;

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use dsp_runtime::Policy;

#[allow(dead_code)]
mod generated {
    include!(concat!(env!("OUT_DIR"), "/policy.rs"));
}
include!(concat!(env!("OUT_DIR"), "/sizes.rs"));

/// The bytecode, in flash.
static BYTECODE: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/policy.dspb"));

#[entry]
fn main() -> ! {
    let policy = match Policy::<f32>::decode(BYTECODE) {
        Ok(p) => p,
        Err(e) => {
            hprintln!("bytecode rejected: {}", e);
            debug::exit(debug::EXIT_FAILURE);
            loop {}
        }
    };
    // Sizes are checked once here; `act` cannot fail afterwards.
    let Ok(evaluator) = policy.evaluator::<4, 1, STACK>() else {
        hprintln!("policy sizes do not match the firmware");
        debug::exit(debug::EXIT_FAILURE);
        loop {}
    };
    hprintln!(
        "policy {} bytes, crc {:08x}, ram {} bytes",
        policy.encoded_len(),
        policy.checksum(),
        policy.eval_ram_bytes()
    );
    for (i, obs) in plant::PROBES.iter().enumerate() {
        let from_bytecode = evaluator.act(obs)[0];
        let from_rust = generated::policy_act(obs)[0];
        hprintln!("probe {} bytecode {:08x} generated {:08x}", i, from_bytecode.to_bits(), from_rust.to_bits());
    }
    let mut state = plant::START;
    let mut steps = 0;
    while steps < plant::STEPS {
        let action = evaluator.act(&state)[0];
        state = plant::step(state, action);
        steps += 1;
        if plant::failed(state) {
            break;
        }
    }
    hprintln!(
        "episode steps {} state {:08x} {:08x} {:08x} {:08x}",
        steps,
        state[0].to_bits(),
        state[1].to_bits(),
        state[2].to_bits(),
        state[3].to_bits()
    );
    debug::exit(debug::EXIT_SUCCESS);
    loop {}
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}
