//! Golden files: every emitter's output for a handful of policies, so that a change to generated
//! code shows up as a reviewable diff. Regenerate with `DSP_BLESS=1 cargo test -p dsp-codegen --test golden`.

use std::path::{Path, PathBuf};

use dsp_codegen::{COptions, FloatType, Math, PolicyFile, RustOptions, emit_c, emit_rust, report};
use dsp_runtime::Op;

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn policies() -> Vec<(String, PolicyFile)> {
    let mut found: Vec<(String, PolicyFile)> = std::fs::read_dir(golden_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .map(|p| {
            let text = std::fs::read_to_string(&p).unwrap();
            let policy = PolicyFile::from_json(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            (p.file_stem().unwrap().to_string_lossy().into_owned(), policy)
        })
        .collect();
    found.sort_by(|a, b| a.0.cmp(&b.0));
    found
}

fn hex_dump(bytes: &[u8]) -> String {
    bytes
        .chunks(16)
        .enumerate()
        .map(|(i, chunk)| {
            let hex: Vec<String> = chunk.iter().map(|b| format!("{b:02x}")).collect();
            format!("{:04x}: {}\n", i * 16, hex.join(" "))
        })
        .collect()
}

/// Every output of every emitter for `policy`, as (file name, contents).
fn outputs(policy: &PolicyFile) -> Vec<(String, String)> {
    let mut files = Vec::new();
    for float in [FloatType::F32, FloatType::F64] {
        let f = float.name();
        let c = emit_c(policy, &COptions { float, ..COptions::default() }).unwrap();
        files.push((format!("c_{f}.h"), c.header));
        files.push((format!("c_{f}.c"), c.source.unwrap()));
        let platform = COptions { float, math: Math::Platform, ..COptions::default() };
        files.push((format!("c_platform_{f}.c"), emit_c(policy, &platform).unwrap().source.unwrap()));
        let single = emit_c(policy, &COptions { float, single_header: true, ..COptions::default() }).unwrap();
        files.push((format!("c_single_{f}.h"), single.header));
        files.push((
            format!("rust_{f}.rs"),
            emit_rust(policy, &RustOptions { float, ..RustOptions::default() }).unwrap(),
        ));
        let bytes = match float {
            FloatType::F32 => policy.to_bytecode::<f32>().unwrap(),
            FloatType::F64 => policy.to_bytecode::<f64>().unwrap(),
        };
        files.push((format!("bytecode_{f}.hex"), hex_dump(&bytes)));
        files.push((format!("report_{f}.txt"), format!("{}\n", report(policy, float).unwrap())));
    }
    files.push(("policy.json".to_string(), policy.to_json()));
    files
}

#[test]
fn emitters_match_the_golden_files() {
    let bless = std::env::var_os("DSP_BLESS").is_some();
    let mut stale = Vec::new();
    for (stem, policy) in policies() {
        let dir = golden_dir().join(&stem);
        for (name, contents) in outputs(&policy) {
            let path = dir.join(&name);
            if bless {
                std::fs::create_dir_all(&dir).unwrap();
                std::fs::write(&path, &contents).unwrap();
            } else if std::fs::read_to_string(&path).ok().as_deref() != Some(contents.as_str()) {
                stale.push(format!("{stem}/{name}"));
            }
        }
    }
    assert!(
        stale.is_empty(),
        "generated code differs from the golden files (rerun with DSP_BLESS=1 and review the diff): {stale:?}"
    );
}

#[test]
fn output_is_deterministic() {
    for (_, policy) in policies() {
        assert_eq!(outputs(&policy), outputs(&policy));
    }
}

#[test]
fn the_every_op_policy_uses_every_op() {
    let (_, policy) = policies().into_iter().find(|(stem, _)| stem == "every_op").unwrap();
    let used: Vec<Op> = policy.actions.iter().flat_map(|e| e.ops()).collect();
    for op in Op::ALL {
        assert!(
            used.contains(op),
            "tests/golden/every_op.json does not use {op}: add it so every backend's output for it is pinned"
        );
    }
}

#[test]
fn written_policy_json_reads_back_identically() {
    for (stem, policy) in policies() {
        let again = PolicyFile::from_json(&policy.to_json()).unwrap_or_else(|e| panic!("{stem}: {e}"));
        assert_eq!(again, policy, "{stem}");
    }
}
