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
    // A named environment fixes the action interface too.
    assert_eq!(
        error(
            r#"{"env": "Pendulum-v0", "action_bounds": [[-2, 2], [-2, 2]], "actions": [{"infix": "s1"}, {"infix": "s2"}]}"#
        ),
        "action_bounds: 2 bounds, but Pendulum-v0 has 1 action(s)"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "action_bounds": [[-1, 1]], "actions": [{"infix": "s1"}]}"#),
        "action_bounds[0]: [-1, 1], but Pendulum-v0's action 1 is bounded by [-2, 2]"
    );
    assert!(
        PolicyFile::from_json(r#"{"env": "Pendulum-v0", "action_bounds": [[-2, 2]], "actions": [{"infix": "s1"}]}"#)
            .is_ok()
    );
}

#[test]
fn a_policy_and_its_actions_are_objects() {
    // serde would read a struct from an array of its fields in order.
    assert_eq!(
        error(r#"[null, "Pendulum-v0", null, null, null, null, [{"infix": "s1"}]]"#),
        ".: a policy is a JSON object ({\"actions\": ...}), not an array"
    );
    assert_eq!(error("3"), ".: a policy is a JSON object ({\"actions\": ...}), not a number");
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [[["s1"], null]]}"#),
        "actions[0]: an action is a JSON object ({\"prefix\": ...} or {\"infix\": ...}), not an array"
    );
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"infix": "s1"}], "provenance": ["0.1.0"]}"#),
        "provenance: a JSON object, not an array"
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
    // Limits name the character where they are passed. 2100 terms and 2099 '+': the parser
    // counts terms as it makes them (each operand, then its operator), so the 4097th is the
    // 2048th '+', at character 5 * 2048 - 2.
    let long = vec!["s1"; 2100].join(" + ");
    assert_eq!(infix(&long), "actions[0].infix: at character 10238: more than 4096 terms, the most a program has");
    // A left-nested sum of 600 terms puts its first operand below 599 additions, more than an
    // expression may nest (dsp_codegen::expr::MAX_DEPTH, 512): the error names the '+' of the
    // first addition too deep.
    let deep = format!("sin(s1){}", " + s2".repeat(599));
    let e = infix(&deep);
    let (at, message) = e
        .strip_prefix("actions[0].infix: at character ")
        .and_then(|rest| rest.split_once(": "))
        .unwrap_or_else(|| panic!("{e}"));
    assert_eq!(
        message, "token 513 lies below more than 512 operators (every term of a long sum or product adds one)",
        "{e}"
    );
    assert_eq!(deep.chars().nth(at.parse().unwrap()), Some('+'), "{e}");
}

#[test]
fn prefix_and_infix_must_agree() {
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["add", "s1", "s2"], "infix": "s2 + s1"}]}"#),
        "actions[0]: prefix and infix differ at prefix token 1 (\"s1\" against \"s2\" in the infix): prefix reads \"s1 + s2\", infix reads \"s2 + s1\""
    );
    // The sign of a zero is part of the constant: 1/x and a clip to [-0, 0] tell them apart.
    assert_eq!(
        error(r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["mul", "-0", "s1"], "infix": "0*s1"}]}"#),
        "actions[0]: prefix and infix differ at prefix token 1 (\"-0\" against \"0\" in the infix): prefix reads \"-0*s1\", infix reads \"0*s1\""
    );
    assert!(
        PolicyFile::from_json(
            r#"{"env": "Pendulum-v0", "actions": [{"prefix": ["mul", "-0", "s1"], "infix": "-0*s1"}]}"#
        )
        .is_ok()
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
    for good in ["cartpole_v2", "policy", "p0", "e", "e_x", "pri", "priy", "i9", "tz", "t0"] {
        assert!(Name::new(good).is_ok(), "{good}");
    }
    for bad in ["", "2fast", "has-dash", "spa ce"] {
        assert_eq!(
            Name::new(bad).unwrap_err().to_string(),
            format!("{bad:?} is not a valid name: use letters, digits and '_', not starting with a digit")
        );
    }
    // Names whose identifiers C or C++ reserve: each error names the identifier and the rule.
    let reserved = |name: &str| Name::new(name).unwrap_err().to_string();
    assert_eq!(
        reserved("_X"),
        "\"_X\" is not a valid name: identifiers starting with '_' are reserved in C (C11 7.1.3): start with a letter"
    );
    assert!(reserved("__reserved").contains("starting with '_' are reserved"));
    assert!(reserved("x_").contains("`x__act` would contain \"__\""), "{}", reserved("x_"));
    assert!(reserved("a__b").contains("\"__\""));
    assert!(reserved("island").contains("`island_act` starts with `is`, reserved for <ctype.h>"));
    assert!(reserved("tomato").contains("`tomato_act` starts with `to`"));
    assert!(reserved("memo").contains("`memo_act` starts with `mem`"));
    assert!(reserved("eval").contains("`EVAL_OBS_SIZE` starts with `E`, reserved for <errno.h>"));
    assert!(reserved("e2").contains("`E2_OBS_SIZE` starts with `E`"));
    assert!(reserved("prix").contains("`PRIX_OBS_SIZE` starts with `PRI`"));
    assert!(reserved("flt_x").contains("`FLT_X_OBS_SIZE` starts with `FLT_`"));
    assert!(reserved("sigma").contains("`SIGMA_OBS_SIZE` starts with `SIG`"));
}
