//! The firmware examples under QEMU: the actions a Cortex-M4F prints must equal, bit for bit,
//! what the host runtime computes in f32.
//!
//! Needs the thumbv7em-none-eabihf Rust target, arm-none-eabi-gcc with newlib, make and
//! qemu-system-arm; `.ci/run` installs them and runs these with `--ignored`.

use std::path::{Path, PathBuf};
use std::process::Command;

use dsp_codegen::{COptions, FloatType, PolicyFile, emit_c, report};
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

/// The probe observations of examples/firmware-c/main.c (its `probes` table, 8 values a row;
/// a policy reads the first `observation_size`). The first four columns are `plant::PROBES`.
const C_PROBES: [[f32; 8]; 8] = [
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.01, -0.02, 0.03, -0.04, 0.05, -0.06, 1.0, 0.0],
    [-0.5, 0.3, -0.1, 0.2, 0.4, -0.3, 0.0, 1.0],
    [1.2, -0.7, 0.15, -0.9, -1.1, 0.8, 1.0, 1.0],
    [0.0, 0.0, 1e-7, -1e-7, 1e-7, -1e-7, 0.0, 0.0],
    [2.0, 1.0, -0.2, 0.19, 0.6, -0.45, 0.0, 0.0],
    [-0.003, 0.004, -0.05, 0.05, -0.25, 0.125, 1.0, 0.0],
    [0.25, -0.25, 0.0625, -0.0625, 1.5, -1.5, 0.0, 1.0],
];

/// dsp-math for the firmware's target, built with cargo.
fn dsp_math_for_thumbv7em() -> PathBuf {
    let out = run(Command::new(env!("CARGO")).args([
        "build",
        "--release",
        "--quiet",
        "-p",
        "dsp-math",
        "--target",
        "thumbv7em-none-eabihf",
        "--message-format=json",
    ]));
    out.lines()
        .filter(|l| l.contains("\"compiler-artifact\"") && l.contains("dsp-math"))
        .flat_map(|l| l.split('"').map(str::to_string).collect::<Vec<_>>())
        .find(|s| s.ends_with("libdsp_math.a"))
        .map(PathBuf::from)
        .expect("cargo listed no libdsp_math.a")
}

/// Builds examples/firmware-c with `policy` as exact C (dsp-math linked), runs it under QEMU
/// and checks every probe's actions against the host runtime, bit for bit. Returns what the
/// device printed and the image's symbols (`arm-none-eabi-nm`).
fn c_firmware(policy_file: &str) -> (String, String) {
    // Both C tests build in examples/firmware-c/build: one at a time.
    static BUILD: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = BUILD.lock().unwrap_or_else(|e| e.into_inner());
    let path = examples().join("policies").join(policy_file);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let policy = PolicyFile::from_json(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let bytes = policy.to_bytecode::<f32>().unwrap();
    let dir = examples().join("firmware-c");
    let build = dir.join("build");
    std::fs::create_dir_all(&build).unwrap();
    let c = emit_c(&policy, &COptions::default()).unwrap();
    std::fs::write(build.join("policy.h"), c.header).unwrap();
    std::fs::write(build.join("policy.c"), c.source.unwrap()).unwrap();
    let math = dsp_math_for_thumbv7em();
    // The policy is generated above, so make's own generation rule has nothing to do; the
    // objects are rebuilt for each policy.
    let _ = std::fs::remove_file(build.join("policy.o"));
    let _ = std::fs::remove_file(build.join("main.o"));
    run(Command::new("make")
        .arg("-C")
        .arg(&dir)
        .arg("CODEGEN=false")
        .arg(format!("DSP_MATH={}", math.display()))
        .arg("build/firmware.elf"));
    let output = qemu(&build.join("firmware.elf"));
    let decoded = Policy::<f32>::decode(&bytes).unwrap();
    let mut act = vec![0.0f32; decoded.n_outputs()];
    let mut scratch = vec![0.0f32; decoded.stack_depth()];
    let probes = lines(&output, "probe ");
    assert_eq!(probes.len(), C_PROBES.len(), "{output}");
    for (line, probe) in probes.iter().zip(&C_PROBES) {
        decoded.act(&probe[..policy.observation_size], &mut act, &mut scratch).unwrap();
        let want: Vec<u32> = act.iter().map(|a| a.to_bits()).collect();
        let got: Vec<u32> = line[3..].iter().map(|h| u32::from_str_radix(h, 16).unwrap()).collect();
        assert_eq!(got, want, "{policy_file}: C on the device vs the host runtime: {line:?}");
    }
    let symbols = run(Command::new("arm-none-eabi-nm").arg(build.join("firmware.elf")));
    (output, symbols)
}

#[test]
#[ignore = "needs qemu-system-arm, arm-none-eabi-gcc with newlib and make; .ci/run runs it"]
fn c_firmware_matches_the_host_runtime() {
    let (output, _) = c_firmware("CartPoleContinuous-v0.json");
    assert!(output.contains("episode steps "), "{output}");
}

/// The LunarLander policy calls transcendental functions: exact C links dsp-math's for each of
/// them, and the device computes the host runtime's actions bit for bit. Two at least, so that
/// the image links more than one of dsp-math's functions side by side.
#[test]
#[ignore = "needs qemu-system-arm, arm-none-eabi-gcc with newlib and make; .ci/run runs it"]
fn c_firmware_with_transcendental_ops_matches_the_host_runtime() {
    let path = examples().join("policies/LunarLanderContinuous-v2.json");
    let policy = PolicyFile::from_json(&std::fs::read_to_string(&path).unwrap()).unwrap();
    // The functions `dsp-codegen --report` lists for the policy in f32, as the firmware runs it.
    let functions = report(&policy, FloatType::F32).unwrap().math_functions;
    assert!(functions.len() >= 2, "the policy calls too few functions to test the linking: {functions:?}");
    let (_, symbols) = c_firmware("LunarLanderContinuous-v2.json");
    // The image calls dsp-math's functions, not newlib's, which differ from the runtime on
    // some inputs (docs/semantics.md gives the probes `make MATH=platform` prints otherwise).
    for f in functions {
        assert!(symbols.lines().any(|l| l.ends_with(&format!(" T {f}"))), "{f} is not in the image");
    }
}

/// Every dsp-math function linked into one Cortex-M4F image with nothing else: no symbol of a
/// panic path survives (the crate's panic handler is unreachable), and the size is printed.
#[test]
#[ignore = "needs arm-none-eabi-gcc and the thumbv7em-none-eabihf target; .ci/run runs it"]
fn dsp_math_on_thumbv7em_has_no_panic_path() {
    let math = dsp_math_for_thumbv7em();
    let dir = tempfile::tempdir().unwrap();
    let mut c = String::from("volatile float v;\nvolatile double w;\nvoid entry(void);\n");
    let mut body = String::from("void entry(void) {\n");
    for e in dsp_math::EXPORTS {
        c.push_str(&format!("float {}(float);\ndouble {}(double);\n", e.f32_symbol, e.f64_symbol));
        body.push_str(&format!("    v = {}(v);\n    w = {}(w);\n", e.f32_symbol, e.f64_symbol));
    }
    c.push_str(&body);
    c.push_str("}\n");
    std::fs::write(dir.path().join("all.c"), c).unwrap();
    let arch = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"];
    run(Command::new("arm-none-eabi-gcc")
        .args(arch)
        .args(["-Os", "-c", "all.c", "-o", "all.o"])
        .current_dir(dir.path()));
    run(Command::new("arm-none-eabi-gcc")
        .args(arch)
        .args(["-nostdlib", "-Wl,--gc-sections", "-Wl,-e,entry", "all.o"])
        .arg(&math)
        .args(["-o", "all.elf"])
        .current_dir(dir.path()));
    let symbols = run(Command::new("arm-none-eabi-nm").arg(dir.path().join("all.elf")));
    for e in dsp_math::EXPORTS {
        assert!(symbols.contains(&format!(" T {}\n", e.f32_symbol)), "{} not linked", e.f32_symbol);
    }
    let panics: Vec<&str> = symbols.lines().filter(|l| l.contains("panic") || l.contains("unwind")).collect();
    assert!(panics.is_empty(), "panic paths in dsp-math on thumbv7em: {panics:?}");
    eprintln!("{}", run(Command::new("arm-none-eabi-size").arg(dir.path().join("all.elf"))));
}
