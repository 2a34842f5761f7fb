//! The fuzzers' oracles, driven by a seeded generator: at least 100,000 cases each, plus every
//! committed regression input in `fuzz/regressions/<target>/`.

use arbitrary::Unstructured;
use dsp_tests::{generate, oracles};

const CASES: u64 = 100_000;

fn regressions(target: &str) -> Vec<Vec<u8>> {
    files_in(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions").join(target))
}

/// Every file of `dir` (but its README), in name order.
fn files_in(dir: &std::path::Path) -> Vec<Vec<u8>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .into_iter()
        .filter(|p| p.is_file() && p.extension().is_none_or(|e| e != "md"))
        .map(|p| std::fs::read(p).unwrap())
        .collect()
}

/// Bytes for the decoder: a quarter raw, a quarter valid encodings of random policies, the rest
/// such encodings with random corruptions (flips, truncations, insertions), so that every layer
/// of validation is reached.
fn decoder_input(seed: u64) -> Vec<u8> {
    let bytes = generate::seeded_bytes(seed, 2048);
    let mut u = Unstructured::new(&bytes);
    let kind = u.int_in_range(0u8..=3).unwrap_or(0);
    if kind == 0 {
        let len = u.int_in_range(0usize..=120).unwrap_or(0);
        return (0..len).map(|_| u.arbitrary::<u8>().unwrap_or(0)).collect();
    }
    let Ok(policy) = generate::policy(&mut u) else { return bytes[..64].to_vec() };
    let mut encoded = match u.ratio(1, 2).unwrap_or(true) {
        true => policy.to_bytecode::<f32>().unwrap_or_else(|_| policy.to_bytecode::<f64>().expect("f64 encodes")),
        false => policy.to_bytecode::<f64>().expect("f64 encodes"),
    };
    let corruptions = if kind == 1 { 0 } else { u.int_in_range(1u8..=3).unwrap_or(1) };
    for _ in 0..corruptions {
        let at = u.int_in_range(0..=encoded.len() - 1).unwrap_or(0);
        match u.int_in_range(0u8..=3).unwrap_or(0) {
            0 => encoded[at] ^= 1 << u.int_in_range(0u8..=7).unwrap_or(0),
            1 => encoded[at] = u.arbitrary().unwrap_or(0),
            2 => encoded.truncate(at.max(1)),
            _ => encoded.insert(at, u.arbitrary().unwrap_or(0)),
        }
    }
    encoded
}

#[test]
fn decode_oracle() {
    let mut accepted = 0;
    for seed in 0..CASES {
        let input = decoder_input(seed);
        accepted += usize::from(
            dsp_runtime::Policy::<f32>::decode(&input).is_ok() || dsp_runtime::Policy::<f64>::decode(&input).is_ok(),
        );
        oracles::decode(&input);
    }
    // Enough inputs pass validation for the evaluation checks to matter.
    assert!(accepted as u64 > CASES / 5, "only {accepted} inputs decoded");
    for input in regressions("decode") {
        oracles::decode(&input);
    }
}

#[test]
fn differential_oracle() {
    for seed in 0..CASES {
        oracles::differential(&generate::seeded_bytes(seed, 1024));
    }
    for input in regressions("differential") {
        oracles::differential(&input);
    }
}

#[test]
fn policy_json_oracle() {
    // Arbitrary text rarely parses; the printed forms of random policies, cut and mangled, do.
    for seed in 0..CASES {
        let bytes = generate::seeded_bytes(seed, 1024);
        let mut u = Unstructured::new(&bytes);
        let text = match generate::policy(&mut u) {
            Ok(p) if seed % 3 == 0 => p.to_json(),
            Ok(p) if seed % 3 == 1 => dsp_codegen::infix::print(&p.actions[0]),
            Ok(p) => {
                let mut t = p.to_json().into_bytes();
                let cut = (seed as usize * 7919) % t.len();
                t.truncate(cut);
                String::from_utf8_lossy(&t).into_owned()
            }
            Err(_) => String::from_utf8_lossy(&bytes[..64]).into_owned(),
        };
        oracles::policy_json(text.as_bytes());
        oracles::printing(&bytes);
    }
    for input in regressions("policy_json") {
        oracles::policy_json(&input);
    }
}

/// The hostile corpus (tests/hostile), which also seeds the policy_json fuzz target.
#[test]
fn policy_json_oracle_on_hostile_inputs() {
    let corpus = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("hostile");
    let mut seen = 0;
    for kind in ["infix", "policy-json"] {
        for input in files_in(&corpus.join(kind)) {
            oracles::policy_json(&input);
            seen += 1;
        }
    }
    assert!(seen >= 20, "{seen} hostile inputs");
}
