//! `docs/semantics.md` is the specification; this test reads its tables and checks the runtime
//! against every row, in f32 and f64, and that the op table there lists exactly the ops here.

use dsp_runtime::{Op, Policy, PolicyParts, Precision, Token};

const SPEC: &str = include_str!("../../docs/semantics.md");

/// The rows of the first markdown table after `heading`, as trimmed cells (header row skipped).
fn table_after(heading: &str) -> Vec<Vec<String>> {
    let start = SPEC.find(heading).unwrap_or_else(|| panic!("no {heading:?} in semantics.md"));
    SPEC[start..]
        .lines()
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .skip(2)
        .map(|l| l.trim_matches('|').split('|').map(|c| c.trim().trim_matches('`').to_string()).collect())
        .collect()
}

fn parse_value(text: &str) -> f64 {
    match text {
        "nan" => f64::NAN,
        "inf" => f64::INFINITY,
        "-inf" => f64::NEG_INFINITY,
        other => other.parse().unwrap_or_else(|_| panic!("bad number {other:?}")),
    }
}

/// Prefix text (`add exp log s1 1`) into tokens and a constant pool.
fn parse_prefix(text: &str) -> (Vec<Token>, Vec<f64>) {
    let mut consts = Vec::new();
    let tokens = text
        .split_whitespace()
        .map(|word| {
            if let Some(op) = Op::from_name(word) {
                Token::Op(op)
            } else if let Some(k) = word.strip_prefix('s') {
                Token::Input(k.parse::<u8>().expect("input index") - 1)
            } else {
                consts.push(parse_value(word));
                Token::Const(consts.len() as u16 - 1)
            }
        })
        .collect();
    (tokens, consts)
}

fn same(expected: f64, got: f64) -> bool {
    (expected.is_nan() && got.is_nan()) || expected.to_bits() == got.to_bits()
}

fn check_row<T: Precision>(row: &[String], value_col: usize, action_col: usize) -> Result<(), String> {
    let (tokens, consts) = parse_prefix(&row[0]);
    let obs = [T::from_f64(parse_value(&row[1])), T::from_f64(parse_value(&row[2]))];
    let consts: Vec<T> = consts.into_iter().map(T::from_f64).collect();
    let bounds = [(T::from_f64(-5.0), T::from_f64(5.0))];
    let parts = PolicyParts { n_inputs: 2, bounds: &bounds, consts: &consts, programs: &[&tokens] };
    let mut bytes = vec![0; parts.encoded_len().map_err(|e| e.to_string())?];
    parts.encode(&mut bytes).map_err(|e| e.to_string())?;
    let policy = Policy::<T>::decode(&bytes).map_err(|e| e.to_string())?;
    let mut scratch = vec![T::ZERO; policy.stack_depth()];
    let value = policy.program(0).expect("program").eval(&obs, &mut scratch).to_f64();
    let mut action = [T::ZERO];
    policy.act(&obs, &mut action, &mut scratch).map_err(|e| e.to_string())?;
    let want_value = parse_value(&row[value_col]);
    let want_action = parse_value(&row[action_col]);
    if !same(T::from_f64(want_value).to_f64(), value) || !same(want_action, action[0].to_f64()) {
        return Err(format!(
            "f{}: {} at ({}, {}): value {value:?} action {:?}, spec says {} and {}",
            T::WIDTH * 8,
            row[0],
            row[1],
            row[2],
            action[0].to_f64(),
            row[value_col],
            row[action_col]
        ));
    }
    Ok(())
}

#[test]
fn every_edge_case_row_holds_in_both_precisions() {
    let rows = table_after("## Edge cases");
    assert!(rows.len() >= 40, "edge-case table not found or too short");
    let failures: Vec<String> = rows
        .iter()
        .flat_map(|row| [check_row::<f64>(row, 3, 4), check_row::<f32>(row, 5, 6)])
        .filter_map(Result::err)
        .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_spec_op_table_lists_exactly_the_runtime_ops() {
    let listed: Vec<(String, u8)> = table_after("## The op table")
        .into_iter()
        .map(|row| (row[0].clone(), row[1].parse().expect("arity")))
        .collect();
    let ours: Vec<(String, u8)> = Op::ALL.iter().map(|op| (op.name().to_string(), op.arity())).collect();
    assert_eq!(listed, ours, "docs/semantics.md's op table and Op::ALL differ");
}

#[test]
fn every_op_has_an_edge_case() {
    let rows = table_after("## Edge cases");
    for op in Op::ALL {
        assert!(
            rows.iter().any(|row| row[0].split_whitespace().any(|w| w == op.name())),
            "no edge case for {op} in docs/semantics.md"
        );
    }
}
