//! Every class of malformed input gets an error that names where the problem is.

use dsp_codegen::{COptions, EmitError, FloatType, Name, PolicyFile, RustOptions, emit_c, emit_rust};

fn error(json: &str) -> String {
    PolicyFile::from_json(json).map(|_| ()).unwrap_err().to_string()
}

#[test]
fn json_syntax_and_shape() {
    assert_eq!(error("{"), ".: EOF while parsing an object at line 1 column 1");
    assert!(error(r#"{"env": "Pendulum-v0", "actions": []} x"#).starts_with(".: trailing characters at line 1"));
    assert!(
        error(r#"{"acitons": []}"#).starts_with("acitons: unknown field `acitons`, expected one of `format`"),
        "{}",
        error(r#"{"acitons": []}"#)
    );
    assert!(error(r#"{"env": "Pendulum-v0"}"#).starts_with(".: missing field `actions`"));
    assert!(
        error(r#"{"observation_size": "four", "actions": []}"#)
            .starts_with("observation_size: invalid type: string \"four\"")
    );
    let e = error(r#"{"env": "Pendulum-v0", "actions": [{"infix": "s1", "prefx": []}]}"#);
    assert!(e.starts_with("actions[0].prefx: unknown field `prefx`"), "{e}");
    assert_eq!(
        error(r#"{"format": "dsp-policy/9", "env": "Pendulum-v0", "actions": []}"#),
        "format: unsupported format \"dsp-policy/9\"; this dsp reads \"dsp-policy/1\""
    );
}

#[test]
fn sizes_and_bounds() {
    assert_eq!(
        error(r#"{"actions": [{"infix": "s1"}]}"#),
        "observation_size: missing: give `env` (a built-in environment) or `observation_size`"
    );
    assert_eq!(
        error(r#"{"env": "Nope-v0", "actions": [{"infix": "s1"}]}"#),
        "observation_size: missing, and \"Nope-v0\" is not a built-in environment"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "observation_size": 4, "actions": [{"infix": "s1"}]}"#),
        "observation_size: 4, but Pendulum-v0 has 3"
    );
    assert_eq!(
        error(r#"{"observation_size": 2, "action_bounds": [[1, -1]], "actions": [{"infix": "s1"}]}"#),
        "action_bounds[0]: [1, -1]: bounds must be finite with low <= high"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"infix": "s1"}, {"infix": "s2"}]}"#),
        "actions: 2 expressions for 1 action dimensions"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "action_size": 2, "actions": [{"infix": "s1"}]}"#),
        "action_size: 2, but there are 1 action bounds"
    );
    assert_eq!(
        error(r#"{"observation_size": 0, "action_bounds": [[0, 1]], "actions": [{"infix": "1"}]}"#),
        "observation_size: 0: must be 1 to 255"
    );
}

#[test]
fn prefix_tokens() {
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["add", "s1", "sinh"]}]}"#),
        "actions[0].prefix[2]: \"sinh\" is not a token (an op name like \"mul\", an input like \"s1\", or a finite number)"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["add", "s1", "s4"]}]}"#),
        "actions[0].prefix[2]: s4: the observation has 3 values"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["add", "s1"]}]}"#),
        "actions[0].prefix: incomplete expression: 1 operand(s) missing after token 2"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["s1", "s2"]}]}"#),
        "actions[0].prefix: token 1: the expression is already complete"
    );
    assert!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["mul", "s1", 1e400]}]}"#)
            .starts_with("actions[0].prefix[2]: number out of range")
    );
    assert!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["mul", "s1", "inf"]}]}"#)
            .starts_with("actions[0].prefix[2]: \"inf\" is not a token")
    );
    assert!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["mul", "s1", "NaN"]}]}"#)
            .starts_with("actions[0].prefix[2]: \"NaN\" is not a token")
    );
    assert_eq!(error(r#"{"env": "Pendulum-v0", "actions": [{}]}"#), "actions[0]: needs `prefix` or `infix`");
    // JSON numbers are accepted too.
    let p = PolicyFile::from_json(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["mul", 2.5, "s1"]}]}"#).unwrap();
    assert_eq!(p.formulas(), ["2.5*s1"]);
}

#[test]
fn infix_text() {
    let infix = |text: &str| error(&format!(r#"{{"env": "Pendulum-v0", "actions": [{{"infix": "{text}"}}]}}"#));
    assert_eq!(infix("s1 + "), "actions[0].infix: at character 5: expression ends where an operand was expected");
    assert_eq!(infix("s1 + s2)"), "actions[0].infix: at character 7: unexpected ')'");
    assert_eq!(infix("sin(s1"), "actions[0].infix: at character 6: expected ')' before the end");
    assert_eq!(infix("sinh(s1)"), "actions[0].infix: at character 0: unknown function \"sinh\"");
    assert_eq!(infix("s0 + 1"), "actions[0].infix: at character 0: s0: inputs are s1, s2, ...");
    assert_eq!(infix("2*s9"), "actions[0].infix: at character 2: s9: the observation has 3 values");
    assert_eq!(infix("1e999*s1"), "actions[0].infix: at character 0: 1e999 is not a finite number");
    assert_eq!(infix(""), "actions[0].infix: at character 0: empty expression");
    assert_eq!(infix("2 $ s1"), "actions[0].infix: at character 2: unexpected '$'");
    assert_eq!(infix("add(s1)"), "actions[0].infix: at character 6: expected ',', found ')'");
}

#[test]
fn prefix_and_infix_must_agree() {
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["add", "s1", "s2"], "infix": "s2 + s1"}]}"#),
        "actions[0]: prefix and infix differ: prefix reads \"s1 + s2\", infix reads \"s2 + s1\""
    );
}

#[test]
fn library() {
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "library": ["add", "mul"], "actions": [{"infix": "sin(s1)"}]}"#),
        "actions[0]: uses sin, which is not in the library"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "library": ["add", "s1"], "actions": [{"infix": "s1"}]}"#),
        "library[1]: \"s1\" is not an op name or a number"
    );
}

#[test]
fn emitters_refuse_what_the_precision_cannot_hold() {
    let p = PolicyFile::from_json(r#"{"env": "Pendulum-v0", "actions": [{"infix": "1e300*s1"}]}"#).unwrap();
    let e = emit_c(&p, &COptions::default()).unwrap_err();
    assert_eq!(
        e.to_string(),
        "actions[0].prefix[1]: 1e300 is not finite in f32; the policy cannot run in this precision"
    );
    assert!(matches!(emit_rust(&p, &RustOptions::default()), Err(EmitError::NotRepresentable { .. })));
    assert!(p.to_bytecode::<f32>().is_err());
    let f64_ok = COptions { float: FloatType::F64, ..COptions::default() };
    assert!(emit_c(&p, &f64_ok).is_ok());
    assert!(p.to_bytecode::<f64>().is_ok());
}

#[test]
fn names() {
    assert!(Name::new("cartpole_v2").is_ok());
    for bad in ["", "2fast", "has-dash", "__reserved", "spa ce"] {
        assert_eq!(
            Name::new(bad).unwrap_err().to_string(),
            format!("{bad:?} is not a valid name: use letters, digits and '_', not starting with a digit")
        );
    }
}
