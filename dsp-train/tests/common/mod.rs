//! What the command-line tests share.

use std::path::Path;

/// policy.json without the provenance fields that record when and how long: what two runs of
/// the same search must agree on byte for byte.
pub fn timeless(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .filter(|l| !l.contains("\"wall_seconds\"") && !l.contains("\"created_unix\""))
        .collect::<Vec<_>>()
        .join("\n")
}
