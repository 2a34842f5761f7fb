//! Pins the bytecode: the opcode of every op (append-only) and the exact bytes of the worked
//! example in `docs/bytecode.md`.

use dsp_runtime::{OPCODE_CONST, OPCODE_INPUT, Op, Policy, PolicyParts, Token};

const DOC: &str = include_str!("../../docs/bytecode.md");

/// The published opcodes. Append new ops at the end; never edit an existing line.
const PUBLISHED: &[(u8, &str, u8)] = &[
    (0x01, "add", 2),
    (0x02, "sub", 2),
    (0x03, "mul", 2),
    (0x04, "div", 2),
    (0x05, "sin", 1),
    (0x06, "cos", 1),
    (0x07, "exp", 1),
    (0x08, "log", 1),
    (0x09, "neg", 1),
    (0x0a, "abs", 1),
    (0x0b, "square", 1),
    (0x0c, "sqrt", 1),
    (0x0d, "tanh", 1),
];

#[test]
fn opcodes_are_the_published_ones() {
    let ours: Vec<(u8, &str, u8)> = Op::ALL.iter().map(|op| (op.opcode(), op.name(), op.arity())).collect();
    assert_eq!(ours, PUBLISHED, "an opcode changed or an op is missing from PUBLISHED");
    assert_eq!((OPCODE_INPUT, OPCODE_CONST), (0x40, 0x41));
    for &(code, name, _) in PUBLISHED {
        assert_eq!(Op::from_opcode(code).map(Op::name), Some(name));
    }
}

#[test]
fn the_documented_opcode_table_matches() {
    let start = DOC.find("| opcode | op | arity |").expect("opcode table in bytecode.md");
    let rows: Vec<(u8, String, u8)> = DOC[start..]
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split('|').map(|c| c.trim().trim_matches('`')).collect();
            (u8::from_str_radix(cells[0], 16).expect("hex"), cells[1].to_string(), cells[2].parse().expect("arity"))
        })
        .collect();
    let published: Vec<(u8, String, u8)> = PUBLISHED.iter().map(|&(c, n, a)| (c, n.to_string(), a)).collect();
    assert_eq!(rows, published);
}

fn documented_example_bytes() -> Vec<u8> {
    let start = DOC.find("```text").expect("hex dump in bytecode.md") + "```text".len();
    let end = start + DOC[start..].find("```").expect("end of hex dump");
    DOC[start..end]
        .lines()
        .filter_map(|l| l.split_once(':'))
        .flat_map(|(_, hex)| {
            hex.split_whitespace().map(|b| u8::from_str_radix(b, 16).expect("hex byte")).collect::<Vec<_>>()
        })
        .collect()
}

#[test]
fn the_worked_example_encodes_to_the_documented_bytes() {
    let program = [Token::Op(Op::Add), Token::Op(Op::Mul), Token::Const(0), Token::Input(2), Token::Input(3)];
    let parts = PolicyParts { n_inputs: 4, bounds: &[(-1.0f32, 1.0)], consts: &[10.0], programs: &[&program] };
    let mut bytes = vec![0; parts.encoded_len().unwrap()];
    parts.encode(&mut bytes).unwrap();
    assert_eq!(bytes, documented_example_bytes());

    let policy = Policy::<f32>::decode(&bytes).unwrap();
    assert_eq!((policy.n_inputs(), policy.n_outputs(), policy.stack_depth()), (4, 1, 3));
    assert_eq!(policy.checksum(), 0x1728_9e3d);
    assert_eq!(policy.eval_ram_bytes(), 12);
    let mut reversed: Vec<Token> = policy.program(0).unwrap().tokens_reversed().collect();
    reversed.reverse();
    assert_eq!(reversed, program);
}
