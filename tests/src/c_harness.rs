//! Compiles generated C with the strict warning set under a given compiler and flags, links it
//! against dsp-math when it calls it, and runs it on given observations.
//!
//! All policies go into one program (one compiler run for hundreds of policies); it prints every
//! action's bits, which the caller compares with the runtime's.

use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use dsp_codegen::{COptions, FloatType, Math, Name, PolicyFile, emit_c};

/// The warning flags of the codegen issue. No `-ffp-contract=off`: the generated code must not
/// need it.
pub const STRICT_FLAGS: &[&str] = &[
    "-Wall",
    "-Wextra",
    "-pedantic",
    "-Werror",
    "-Wdouble-promotion",
    "-Wfloat-conversion",
    "-Wconversion",
    "-Wstrict-prototypes",
    "-Wmissing-prototypes",
];

/// A compiler and the flags it is run with (after [`STRICT_FLAGS`]).
#[derive(Clone, Debug)]
pub struct CConfig {
    /// The compiler's command (`gcc`, `clang`).
    pub compiler: &'static str,
    /// Flags after the strict set: optimization level, `-march`, modes.
    pub flags: Vec<String>,
    /// Every policy as one header with a `static inline` function (inlined into the caller's
    /// loop), instead of a .h/.c pair per policy.
    pub single_header: bool,
    /// Each policy's .c compiled on its own; otherwise the .c files are concatenated into one
    /// translation unit (valid C: every identifier is prefixed), which compiles ten times faster.
    pub separate_units: bool,
}

impl CConfig {
    /// `compiler` with `flags`, a .h/.c pair per policy, all in one translation unit.
    pub fn new(compiler: &'static str, flags: &[&'static str]) -> CConfig {
        CConfig {
            compiler,
            flags: flags.iter().map(|f| f.to_string()).collect(),
            single_header: false,
            separate_units: false,
        }
    }

    /// The configuration as a message names it: compiler, flags, and the layout.
    pub fn describe(&self) -> String {
        format!(
            "{} {}{}",
            self.compiler,
            self.flags.join(" "),
            if self.single_header { " (single header)" } else { "" }
        )
    }
}

/// For each policy, for each observation, the bits of each action (`f32` bits widened to u64).
pub type ActionBits = Vec<Vec<Vec<u64>>>;

/// `libdsp_math.a` for the host, built with cargo (release) on first use.
pub fn dsp_math_library() -> Result<PathBuf, String> {
    static LIBRARY: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    LIBRARY
        .get_or_init(|| {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let out = Command::new(cargo)
                .args(["build", "--release", "--quiet", "-p", "dsp-math", "--message-format=json"])
                .current_dir(env!("CARGO_MANIFEST_DIR"))
                .output()
                .map_err(|e| format!("cargo build -p dsp-math: {e}"))?;
            if !out.status.success() {
                return Err(format!("cargo build -p dsp-math failed:\n{}", String::from_utf8_lossy(&out.stderr)));
            }
            // The artifact message of dsp-math lists its files; take the static library.
            String::from_utf8_lossy(&out.stdout)
                .lines()
                .filter(|l| l.contains("\"compiler-artifact\"") && l.contains("dsp-math"))
                .flat_map(|l| l.split('"').map(str::to_string).collect::<Vec<_>>())
                .find(|s| s.ends_with("libdsp_math.a"))
                .map(PathBuf::from)
                .ok_or_else(|| "cargo build -p dsp-math listed no libdsp_math.a".to_string())
        })
        .clone()
}

/// Generates C for every policy, compiles everything with `config` (linking dsp-math for
/// [`Math::Exact`], `-lm` for [`Math::Platform`]), runs it on `observations[i]` for policy `i`
/// and returns the actions' bits.
pub fn run(
    policies: &[PolicyFile],
    observations: &[Vec<Vec<f64>>],
    float: FloatType,
    math: Math,
    config: &CConfig,
) -> Result<ActionBits, String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let (word, hex_digits, ty) = match float {
        FloatType::F32 => ("uint32_t", 8, "float"),
        FloatType::F64 => ("uint64_t", 16, "double"),
    };
    let mut harness = String::from("#include <stdint.h>\n#include <stdio.h>\n#include <string.h>\n");
    let mut sources = Vec::new();
    let mut unit = String::new();
    let mut calls = String::new();
    for (k, (policy, obs)) in policies.iter().zip(observations).enumerate() {
        let name = Name::new(&format!("p{k}")).map_err(|e| e.to_string())?;
        let options = COptions { name, float, single_header: config.single_header, math, header_name: None };
        let files = emit_c(policy, &options).map_err(|e| format!("policy {k}: {e}"))?;
        write_file(dir.path(), &files.header_name, &files.header)?;
        if let Some(source) = &files.source {
            if config.separate_units {
                write_file(dir.path(), &files.source_name, source)?;
                sources.push(dir.path().join(&files.source_name));
            } else {
                unit.push_str(source);
            }
        }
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
    if !unit.is_empty() {
        write_file(dir.path(), "policies.c", &unit)?;
        sources.push(dir.path().join("policies.c"));
    }

    let exe = dir.path().join("harness");
    let mut command = Command::new(config.compiler);
    command
        .args(STRICT_FLAGS)
        .args(&config.flags)
        .arg(format!("-I{}", dir.path().display()))
        .args(&sources)
        .arg("-o")
        .arg(&exe);
    match math {
        Math::Exact => command.arg(dsp_math_library()?),
        Math::Platform => command.arg("-lm"),
    };
    let output = command.output().map_err(|e| format!("{}: {e}", config.compiler))?;
    if !output.status.success() {
        return Err(format!("{} failed:\n{}", config.describe(), String::from_utf8_lossy(&output.stderr)));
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

/// Compiles one C file with `config` and returns the compiler's stderr if it fails.
pub fn compile_only(source: &str, config: &CConfig) -> Result<(), String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    write_file(dir.path(), "unit.c", source)?;
    let output = Command::new(config.compiler)
        .args(STRICT_FLAGS)
        .args(&config.flags)
        .arg("-c")
        .arg(dir.path().join("unit.c"))
        .arg("-o")
        .arg(dir.path().join("unit.o"))
        .output()
        .map_err(|e| format!("{}: {e}", config.compiler))?;
    if output.status.success() { Ok(()) } else { Err(String::from_utf8_lossy(&output.stderr).into_owned()) }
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
