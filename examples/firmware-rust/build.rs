//! Compiles the trained policy into the firmware, both ways a firmware can carry one:
//! dsp-codegen's generated Rust (`policy.rs`) and dsp-runtime bytecode (`policy.dspb`), plus
//! the stack size the bytecode needs (`sizes.rs`). The library does the work; this script only
//! reads and writes files.

use std::path::PathBuf;

use dsp_codegen::{FloatType, PolicyFile, RustOptions, emit_rust};

const POLICY: &str = "../policies/CartPoleContinuous-v0.json";

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    let policy = PolicyFile::from_json(&std::fs::read_to_string(POLICY)?)?;
    let rust = emit_rust(&policy, &RustOptions { float: FloatType::F32, ..RustOptions::default() })?;
    std::fs::write(out.join("policy.rs"), rust)?;
    let bytes = policy.to_bytecode::<f32>()?;
    let decoded = dsp_runtime::Policy::<f32>::decode(&bytes)?;
    std::fs::write(
        out.join("sizes.rs"),
        format!(
            "/// Scratch values one bytecode evaluation needs.\npub const STACK: usize = {};\n",
            decoded.stack_depth()
        ),
    )?;
    std::fs::write(out.join("policy.dspb"), &bytes)?;
    // cortex-m-rt's link.x includes memory.x from the linker search path.
    std::fs::copy("memory.x", out.join("memory.x"))?;
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={POLICY}");
    println!("cargo:rerun-if-changed=memory.x");
    Ok(())
}
