//! Generates Rust, with dsp-codegen, for the golden policies and a fixed set of random policies,
//! so that `tests/generated_code.rs` can run the generated functions against the runtime.

#[path = "src/generate.rs"]
#[allow(dead_code)]
mod generate;

use std::fmt::Write;
use std::path::Path;

use dsp_codegen::{FloatType, Name, PolicyFile, RustOptions, emit_rust};

/// How many random policies get generated Rust.
const RANDOM_POLICIES: usize = 300;

fn main() {
    let out_dir = std::env::var("OUT_DIR").expect("OUT_DIR");
    let golden = Path::new("../dsp-codegen/tests/golden");
    println!("cargo:rerun-if-changed={}", golden.display());
    println!("cargo:rerun-if-changed=src/generate.rs");

    let mut policies: Vec<(String, PolicyFile)> = Vec::new();
    let mut entries: Vec<_> =
        std::fs::read_dir(golden).expect("golden dir").map(|e| e.expect("entry").path()).collect();
    entries.sort();
    for path in entries.into_iter().filter(|p| p.extension().is_some_and(|e| e == "json")) {
        let text = std::fs::read_to_string(&path).expect("read golden policy");
        let policy = PolicyFile::from_json(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        policies.push((format!("golden/{}", path.file_stem().expect("stem").to_string_lossy()), policy));
    }
    for (k, policy) in generate::fixed_policies(RANDOM_POLICIES).into_iter().enumerate() {
        policies.push((format!("random/{k}"), policy));
    }

    let mut code = String::new();
    let mut table = String::from("pub static POLICIES: &[GeneratedPolicy] = &[\n");
    for (k, (name, policy)) in policies.iter().enumerate() {
        // A policy whose constants overflow f32 has no f32 code: the emitter refuses it, as the
        // runtime's encoder does (tests/generated_code.rs checks that they agree).
        let mut act = Vec::new();
        for float in [FloatType::F32, FloatType::F64] {
            let options =
                RustOptions { name: Name::new("policy").expect("name"), float, runtime_path: "::dsp_runtime".into() };
            let f = float.name();
            match emit_rust(policy, &options) {
                Ok(rust) => {
                    writeln!(code, "#[allow(dead_code)]\npub mod p{k}_{f} {{\n{rust}}}").expect("write");
                    act.push(format!("Some(|o| p{k}_{f}::policy_act(o.try_into().expect(\"size\")).to_vec())"));
                }
                Err(_) => act.push("None".to_string()),
            }
        }
        writeln!(
            table,
            "    GeneratedPolicy {{ name: {name:?}, json: {json:?}, act_f32: {}, act_f64: {} }},",
            act[0],
            act[1],
            json = policy.to_json()
        )
        .expect("write");
    }
    table.push_str("];\n");
    code.push_str(&table);
    std::fs::write(Path::new(&out_dir).join("generated_policies.rs"), code).expect("write generated code");
}
