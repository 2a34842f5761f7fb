//! Compiles generated C with the strict flag set and runs it on given observations.
//!
//! All policies go into one program (one compiler run for hundreds of policies); it prints every
//! action's bits, which the caller compares with the runtime's.

use std::fmt::Write;
use std::path::Path;
use std::process::Command;

use dsp_codegen::{COptions, FloatType, Name, PolicyFile, emit_c};

/// The warning flags of the codegen issue, plus `-ffp-contract=off`.
pub const STRICT_FLAGS: &[&str] = &[
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-pedantic",
    "-Werror",
    "-Wdouble-promotion",
    "-Wfloat-conversion",
    "-Wconversion",
    "-Wstrict-prototypes",
    "-Wmissing-prototypes",
    "-ffp-contract=off",
];

/// For each policy, for each observation, the bits of each action (`f32` bits widened to u64).
pub type ActionBits = Vec<Vec<Vec<u64>>>;

/// Generates C for every policy, compiles everything with `gcc STRICT_FLAGS -O2` against the
/// platform's libm, runs it on `observations[i]` for policy `i` and returns the actions' bits.
pub fn run(policies: &[PolicyFile], observations: &[Vec<Vec<f64>>], float: FloatType) -> Result<ActionBits, String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let (word, hex_digits, ty) = match float {
        FloatType::F32 => ("uint32_t", 8, "float"),
        FloatType::F64 => ("uint64_t", 16, "double"),
    };
    let mut harness = String::from("#include <stdint.h>\n#include <stdio.h>\n#include <string.h>\n");
    let mut sources = Vec::new();
    let mut calls = String::new();
    for (k, (policy, obs)) in policies.iter().zip(observations).enumerate() {
        let name = Name::new(&format!("p{k}")).map_err(|e| e.to_string())?;
        let files =
            emit_c(policy, &COptions { name, float, single_header: false }).map_err(|e| format!("policy {k}: {e}"))?;
        write_file(dir.path(), &files.header_name, &files.header)?;
        write_file(dir.path(), &files.source_name, files.source.as_deref().unwrap_or_default())?;
        sources.push(dir.path().join(&files.source_name));
        let (n_in, n_out) = (policy.observation_size, policy.action_bounds.len());
        writeln!(harness, "#include \"{}\"", files.header_name).ok();
        writeln!(harness, "static const {word} in_p{k}[{}][{n_in}] = {{", obs.len().max(1)).ok();
        for o in obs {
            let words: Vec<String> = o.iter().map(|&v| format!("UINT64_C(0x{:x})", bits(v, float))).collect();
            writeln!(harness, "  {{{}}},", words.join(", ")).ok();
        }
        writeln!(harness, "}};").ok();
        writeln!(
            calls,
            "  for (i = 0; i < {n}; i++) {{ {ty} o[{n_in}], a[{n_out}]; {word} b; int j; memcpy(o, in_p{k}[i], sizeof o); p{k}_act(o, a);\n    \
             printf(\"{k}\"); for (j = 0; j < {n_out}; j++) {{ memcpy(&b, &a[j], sizeof b); printf(\" %0{hex_digits}llx\", (unsigned long long)b); }} printf(\"\\n\"); }}",
            n = obs.len()
        )
        .ok();
    }
    write!(harness, "int main(void) {{\n  int i;\n{calls}  return 0;\n}}\n").ok();
    // The input tables are written with UINT64_C; narrow them explicitly for f32 so that
    // -Wconversion stays quiet without weakening the flags.
    let harness = if float == FloatType::F32 { harness.replace("UINT64_C(", "(uint32_t)UINT64_C(") } else { harness };
    write_file(dir.path(), "harness.c", &harness)?;
    sources.push(dir.path().join("harness.c"));

    let compiler = "gcc";
    let exe = dir.path().join("harness");
    let output = Command::new(compiler)
        .args(STRICT_FLAGS)
        .arg("-O2")
        .arg(format!("-I{}", dir.path().display()))
        .args(&sources)
        .arg("-o")
        .arg(&exe)
        .arg("-lm")
        .output()
        .map_err(|e| format!("{compiler}: {e}"))?;
    if !output.status.success() {
        return Err(format!("{compiler} failed:\n{}", String::from_utf8_lossy(&output.stderr)));
    }
    let run = Command::new(&exe).output().map_err(|e| e.to_string())?;
    if !run.status.success() {
        return Err(format!("generated program failed: {}", String::from_utf8_lossy(&run.stderr)));
    }
    let mut results: ActionBits = observations.iter().map(|o| Vec::with_capacity(o.len())).collect();
    for line in String::from_utf8_lossy(&run.stdout).lines() {
        let mut words = line.split_whitespace();
        let k: usize = words.next().and_then(|w| w.parse().ok()).ok_or("bad harness output")?;
        let values = words
            .map(|w| u64::from_str_radix(w, 16).map_err(|e| e.to_string()))
            .collect::<Result<Vec<u64>, String>>()?;
        results[k].push(values);
    }
    Ok(results)
}

fn bits(value: f64, float: FloatType) -> u64 {
    match float {
        FloatType::F32 => u64::from((value as f32).to_bits()),
        FloatType::F64 => value.to_bits(),
    }
}

fn write_file(dir: &Path, name: &str, text: &str) -> Result<(), String> {
    std::fs::write(dir.join(name), text).map_err(|e| format!("{name}: {e}"))
}
