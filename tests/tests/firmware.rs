//! The firmware examples under QEMU: the actions a Cortex-M4F prints must equal, bit for bit,
//! what the host runtime computes in f32.
//!
//! Needs the thumbv7em-none-eabihf Rust target, arm-none-eabi-gcc with newlib, make and
//! qemu-system-arm; `.ci/run` installs them and runs these with `--ignored`.

use std::path::{Path, PathBuf};
use std::process::Command;

use dsp_codegen::{COptions, PolicyFile, emit_c};
use dsp_runtime::Policy;

#[path = "../../examples/firmware-rust/src/plant.rs"]
mod plant;

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples")
}

fn policy() -> (PolicyFile, Vec<u8>) {
    let path = examples().join("policies/CartPoleContinuous-v0.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let policy = PolicyFile::from_json(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let bytes = policy.to_bytecode::<f32>().unwrap();
    (policy, bytes)
}

fn run(command: &mut Command) -> String {
    let out = command.output().unwrap_or_else(|e| panic!("{command:?}: {e}"));
    assert!(
        out.status.success(),
        "{command:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn qemu(elf: &Path) -> String {
    run(Command::new("timeout")
        .args([
            "60",
            "qemu-system-arm",
            "-cpu",
            "cortex-m4",
            "-machine",
            "mps2-an386",
            "-nographic",
            "-semihosting-config",
            "enable=on,target=native",
            "-kernel",
        ])
        .arg(elf))
}

/// The host runtime's f32 action bits at each probe.
fn host_probe_bits(bytes: &[u8]) -> Vec<u32> {
    let p = Policy::<f32>::decode(bytes).unwrap();
    let mut act = [0.0f32];
    let mut scratch = vec![0.0f32; p.stack_depth()];
    plant::PROBES
        .iter()
        .map(|o| {
            p.act(o, &mut act, &mut scratch).unwrap();
            act[0].to_bits()
        })
        .collect()
}

/// The `(field, value)` pairs of the lines starting with `prefix`.
fn lines<'a>(output: &'a str, prefix: &str) -> Vec<Vec<&'a str>> {
    output.lines().filter(|l| l.starts_with(prefix)).map(|l| l.split_whitespace().collect()).collect()
}

#[test]
#[ignore = "needs qemu-system-arm and the thumbv7em-none-eabihf target; .ci/run runs it"]
fn rust_firmware_matches_the_host_runtime() {
    let (_, bytes) = policy();
    let dir = examples().join("firmware-rust");
    run(Command::new(env!("CARGO"))
        .args(["build", "--release", "--quiet"])
        .current_dir(&dir)
        .env_remove("CARGO_TARGET_DIR"));
    let output = qemu(&dir.join("target/thumbv7em-none-eabihf/release/dsp-firmware-example"));
    let want = host_probe_bits(&bytes);
    let probes = lines(&output, "probe ");
    assert_eq!(probes.len(), want.len(), "{output}");
    for (line, want) in probes.iter().zip(&want) {
        assert_eq!(u32::from_str_radix(line[3], 16).unwrap(), *want, "bytecode on the device vs the host: {line:?}");
        assert_eq!(
            u32::from_str_radix(line[5], 16).unwrap(),
            *want,
            "generated Rust on the device vs the host: {line:?}"
        );
    }
    // The closed loop, replayed on the host with the same plant and the host runtime.
    let p = Policy::<f32>::decode(&bytes).unwrap();
    let mut scratch = vec![0.0f32; p.stack_depth()];
    let mut act = [0.0f32];
    let (mut state, mut steps) = (plant::START, 0);
    while steps < plant::STEPS {
        p.act(&state, &mut act, &mut scratch).unwrap();
        state = plant::step(state, act[0]);
        steps += 1;
        if plant::failed(state) {
            break;
        }
    }
    let episode = &lines(&output, "episode ")[0];
    assert_eq!(episode[2], steps.to_string(), "{output}");
    let device_state: Vec<u32> = episode[4..8].iter().map(|h| u32::from_str_radix(h, 16).unwrap()).collect();
    assert_eq!(device_state, state.map(f32::to_bits), "final state on the device vs the host");
}

#[test]
#[ignore = "needs qemu-system-arm, arm-none-eabi-gcc with newlib and make; .ci/run runs it"]
fn c_firmware_matches_the_host_runtime() {
    let (policy, bytes) = policy();
    assert!(!policy.actions[0].uses_transcendental(), "bit-exact C needs a policy without transcendental ops");
    let dir = examples().join("firmware-c");
    let build = dir.join("build");
    std::fs::create_dir_all(&build).unwrap();
    let c = emit_c(&policy, &COptions::default()).unwrap();
    std::fs::write(build.join("policy.h"), c.header).unwrap();
    std::fs::write(build.join("policy.c"), c.source.unwrap()).unwrap();
    // The policy is generated above, so make's own generation rule has nothing to do.
    run(Command::new("make").arg("-C").arg(&dir).arg("CODEGEN=false").arg("build/firmware.elf"));
    let output = qemu(&build.join("firmware.elf"));
    let want = host_probe_bits(&bytes);
    let probes = lines(&output, "probe ");
    assert_eq!(probes.len(), want.len(), "{output}");
    for (line, want) in probes.iter().zip(&want) {
        assert_eq!(u32::from_str_radix(line[3], 16).unwrap(), *want, "C on the device vs the host runtime: {line:?}");
    }
    assert!(output.contains("episode steps "), "{output}");
}
