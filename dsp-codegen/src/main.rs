//! `dsp-codegen`: policy.json into C, Rust or bytecode, or a report of what it costs.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, ValueEnum};

use dsp_codegen::{COptions, FloatType, Math, Name, PolicyFile, RustOptions, emit_c, emit_rust, report};

#[derive(Parser, Debug)]
#[command(name = "dsp-codegen", version, about = "Compile a dsp policy.json into C, Rust or bytecode")]
struct Cli {
    /// What to generate.
    #[arg(long, value_enum, required_unless_present = "report", conflicts_with = "report")]
    emit: Option<Emit>,
    /// Print ops per action, stack depth, RAM, bytecode size and checksum instead.
    #[arg(long)]
    report: bool,
    /// The floating-point type of the generated code or bytecode.
    #[arg(long = "float", value_enum, default_value_t = Float::F32)]
    float: Float,
    /// Prefix of generated identifiers (`<name>_act`) and default output file name.
    #[arg(long, default_value = "policy")]
    name: String,
    /// C only: one header holding everything.
    #[arg(long)]
    single_header: bool,
    /// C only: `exact` calls dsp-math's functions (link libdsp_math.a), bit for bit the
    /// runtime's; `platform` calls <math.h> (link -lm), whose results differ.
    #[arg(long, value_enum, default_value_t = MathArg::Exact)]
    math: MathArg,
    /// Output path (C: the header's path or the base name of the .h/.c pair; `-`: stdout).
    #[arg(short = 'o', long = "output")]
    output: Option<PathBuf>,
    /// The policy file.
    policy: PathBuf,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Emit {
    C,
    Rust,
    Bytecode,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum MathArg {
    Exact,
    Platform,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Float {
    F32,
    F64,
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // --help and --version go to stdout with status 0; usage errors print clap's whole
        // message (which argument, the usage line) and exit with 2.
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("dsp-codegen: {message}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: &Cli) -> Result<(), String> {
    let name = Name::new(&cli.name).map_err(|e| format!("--name: {e}"))?;
    let float = match cli.float {
        Float::F32 => FloatType::F32,
        Float::F64 => FloatType::F64,
    };
    let shown = cli.policy.display();
    let text = std::fs::read_to_string(&cli.policy).map_err(|e| format!("{shown}: {e}"))?;
    let policy = PolicyFile::from_json(&text).map_err(|e| format!("{shown}: {e}"))?;
    if cli.single_header && !matches!(cli.emit, Some(Emit::C)) {
        return Err("--single-header applies to --emit c only".into());
    }
    if cli.math != MathArg::Exact && !matches!(cli.emit, Some(Emit::C)) {
        return Err("--math applies to --emit c only".into());
    }
    let math = match cli.math {
        MathArg::Exact => Math::Exact,
        MathArg::Platform => Math::Platform,
    };
    if cli.report {
        let r = report(&policy, float).map_err(|e| format!("{shown}: {e}"))?;
        println!("{r}");
        return Ok(());
    }
    match cli.emit {
        Some(Emit::C) => {
            let to_stdout = cli.single_header && cli.output.as_deref() == Some(Path::new("-"));
            let default_header = format!("{}.h", name.as_str());
            let default_source = format!("{}.c", name.as_str());
            let paths =
                if to_stdout { None } else { Some(c_paths(cli.output.as_deref(), &default_header, &default_source)?) };
            // The .c includes its header by the name it is written under (`-o dir/ctrl.h`: "ctrl.h").
            let header_name = paths.as_ref().and_then(|(h, _)| h.file_name()).map(|f| f.to_string_lossy().into_owned());
            let options = COptions { name, float, single_header: cli.single_header, math, header_name };
            let files = emit_c(&policy, &options).map_err(|e| format!("{shown}: {e}"))?;
            let Some((header_path, source_path)) = paths else {
                return write_output(Path::new("-"), files.header.as_bytes());
            };
            write_output(&header_path, files.header.as_bytes())?;
            if let Some(source) = &files.source {
                write_output(&source_path, source.as_bytes())?;
                eprintln!("wrote {} and {}", header_path.display(), source_path.display());
            } else {
                eprintln!("wrote {}", header_path.display());
            }
        }
        Some(Emit::Rust) => {
            let code = emit_rust(&policy, &RustOptions { name: name.clone(), float, ..RustOptions::default() })
                .map_err(|e| format!("{shown}: {e}"))?;
            let path = cli.output.clone().unwrap_or_else(|| PathBuf::from(format!("{}.rs", name.as_str())));
            write_output(&path, code.as_bytes())?;
        }
        Some(Emit::Bytecode) => {
            dsp_codegen::check_representable(&policy, float).map_err(|e| format!("{shown}: {e}"))?;
            let bytes = match float {
                FloatType::F32 => policy.to_bytecode::<f32>(),
                FloatType::F64 => policy.to_bytecode::<f64>(),
            }
            .map_err(|e| format!("{shown}: {e}"))?;
            let path = cli.output.clone().unwrap_or_else(|| PathBuf::from(format!("{}.dspb", name.as_str())));
            write_output(&path, &bytes)?;
        }
        None => return Err("nothing to do: give --emit or --report".into()),
    }
    Ok(())
}

/// The header and source paths for C output.
fn c_paths(output: Option<&Path>, header: &str, source: &str) -> Result<(PathBuf, PathBuf), String> {
    match output {
        None => Ok((PathBuf::from(header), PathBuf::from(source))),
        Some(p) if p == Path::new("-") => {
            Err("-o -: C output is a .h and a .c file; give a path, or --single-header".into())
        }
        Some(p) => {
            let base = match p.extension().and_then(|e| e.to_str()) {
                Some("h" | "c") => p.with_extension(""),
                _ => p.to_path_buf(),
            };
            Ok((base.with_extension("h"), base.with_extension("c")))
        }
    }
}

/// Writes `bytes` to `path` atomically ([`dsp_cli::write_atomically`]), or to stdout for `-`.
fn write_output(path: &Path, bytes: &[u8]) -> Result<(), String> {
    if path == Path::new("-") {
        let mut out = std::io::stdout().lock();
        return out.write_all(bytes).and_then(|()| out.flush()).map_err(|e| format!("stdout: {e}"));
    }
    dsp_cli::write_atomically(path, bytes).map_err(|e| format!("{}: {e}", path.display()))
}
