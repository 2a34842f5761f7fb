//! The command line: outputs land where asked, atomically; every error is one line and a
//! non-zero exit.

use std::path::Path;
use std::process::{Command, Output};

fn codegen(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dsp-codegen")).args(args).current_dir(dir).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn policy_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("p.json"),
        r#"{"env": "CartPoleContinuous-v0", "actions": [{"infix": "10*s3 + s4"}]}"#,
    )
    .unwrap();
    dir
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

#[test]
fn emits_each_kind() {
    let dir = policy_dir();
    let d = dir.path();
    assert!(codegen(&["--emit", "c", "p.json"], d).status.success());
    // The output directory must exist: nothing is created behind the user's back.
    assert!(!codegen(&["--emit", "c", "--name", "cart", "-o", "out/cart.c", "p.json"], d).status.success());
    std::fs::create_dir(d.join("out")).unwrap();
    assert!(codegen(&["--emit", "c", "--name", "cart", "-o", "out/cart.c", "p.json"], d).status.success());
    assert!(
        codegen(&["--emit", "c", "--single-header", "--float", "f64", "-o", "one.h", "p.json"], d).status.success()
    );
    assert!(codegen(&["--emit", "rust", "p.json"], d).status.success());
    assert!(codegen(&["--emit", "bytecode", "p.json"], d).status.success());
    assert_eq!(files_in(d), ["one.h", "out", "p.json", "policy.c", "policy.dspb", "policy.h", "policy.rs"]);
    assert_eq!(files_in(&d.join("out")), ["cart.c", "cart.h"]);
    assert!(
        std::fs::read_to_string(d.join("out/cart.h"))
            .unwrap()
            .contains("void cart_act(const float obs[4], float act[1]);")
    );
    assert!(
        std::fs::read_to_string(d.join("one.h"))
            .unwrap()
            .contains("static inline void policy_act(const double obs[4], double act[1])")
    );
    assert_eq!(std::fs::read(d.join("policy.dspb")).unwrap().len(), 43);

    let stdout = codegen(&["--emit", "rust", "-o", "-", "p.json"], d);
    assert!(String::from_utf8_lossy(&stdout.stdout).contains("pub fn policy_act(obs: &[f32; 4]) -> [f32; 1]"));
    let stdout = codegen(&["--emit", "c", "--single-header", "-o", "-", "p.json"], d);
    assert!(
        String::from_utf8_lossy(&stdout.stdout)
            .contains("static inline void policy_act(const float obs[4], float act[1])")
    );
    // A .h and .c pair cannot both go to stdout.
    let both = codegen(&["--emit", "c", "-o", "-", "p.json"], d);
    assert!(!both.status.success() && stderr(&both).contains("give a path, or --single-header"), "{}", stderr(&both));
}

/// `-o dir/ctrl.h` without `--name`: the .c includes the header it is written next to, and the
/// pair compiles.
#[test]
fn the_source_includes_its_header_by_the_name_it_is_written_under() {
    let dir = policy_dir();
    let d = dir.path();
    std::fs::create_dir(d.join("dir")).unwrap();
    assert!(codegen(&["--emit", "c", "-o", "dir/ctrl.h", "p.json"], d).status.success());
    assert_eq!(files_in(&d.join("dir")), ["ctrl.c", "ctrl.h"]);
    let source = std::fs::read_to_string(d.join("dir/ctrl.c")).unwrap();
    assert!(source.contains("#include \"ctrl.h\""), "{source}");
    assert!(!source.contains("policy.h"), "{source}");
    let out = Command::new("cc")
        .args(["-std=c99", "-Wall", "-Werror", "-c", "ctrl.c", "-o", "ctrl.o"])
        .current_dir(d.join("dir"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn math_is_exact_by_default_and_platform_on_request() {
    let dir = policy_dir();
    let d = dir.path();
    std::fs::write(
        d.join("sin.json"),
        r#"{"observation_size": 1, "action_bounds": [[-1, 1]], "actions": [{"infix": "sin(s1)"}]}"#,
    )
    .unwrap();
    assert!(codegen(&["--emit", "c", "-o", "exact", "sin.json"], d).status.success());
    assert!(codegen(&["--emit", "c", "--math", "platform", "-o", "platform", "sin.json"], d).status.success());
    let exact = std::fs::read_to_string(d.join("exact.c")).unwrap();
    let platform = std::fs::read_to_string(d.join("platform.c")).unwrap();
    assert!(exact.contains("float dsp_sinf(float x);") && exact.contains("dsp_sinf(obs[0])"), "{exact}");
    assert!(!exact.contains("math.h"));
    assert!(platform.contains("#include <math.h>") && platform.contains("sinf(obs[0])"), "{platform}");
    assert!(!platform.contains("dsp_sinf"));
    let wrong = codegen(&["--emit", "rust", "--math", "platform", "sin.json"], d);
    assert!(
        !wrong.status.success() && stderr(&wrong).contains("--math applies to --emit c only"),
        "{}",
        stderr(&wrong)
    );
}

#[test]
fn report() {
    let dir = policy_dir();
    let out = codegen(&["--report", "p.json"], dir.path());
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("a1 = 10*s3 + s4"), "{text}");
    assert!(text.contains("bytecode size         43 bytes"), "{text}");
    assert!(text.contains("checksum              0x17289e3d (CRC-32)"), "{text}");
}

#[test]
fn errors_are_one_line_and_fail() {
    let dir = policy_dir();
    let d = dir.path();
    std::fs::write(d.join("bad.json"), "{\"env\": \"Pendulum-v0\", \"actions\": [{\"infix\": \"s1 +\"}]}").unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["--emit", "c", "missing.json"], "dsp-codegen: missing.json: No such file or directory (os error 2)\n"),
        (
            &["--emit", "c", "bad.json"],
            "dsp-codegen: bad.json: actions[0].infix: at character 4: expression ends where an operand was expected\n",
        ),
        (
            &["--emit", "c", "--name", "9lives", "p.json"],
            "dsp-codegen: --name: \"9lives\" is not a valid name: use letters, digits and '_', not starting with a digit\n",
        ),
        (&["--emit", "c", "-o", "no/such/dir/x", "p.json"], ""),
    ];
    for (args, message) in cases {
        let out = codegen(args, d);
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = stderr(&out);
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        if !message.is_empty() {
            assert_eq!(err, *message, "{args:?}");
        }
    }
    // Nothing half-written is left behind.
    assert_eq!(files_in(d), ["bad.json", "p.json"]);
}

/// Usage errors print clap's whole message, which names the argument, and exit with 2.
#[test]
fn usage_errors_name_the_argument_and_exit_2() {
    let dir = policy_dir();
    let cases: &[(&[&str], &str)] = &[
        (&["--emit", "c", "--frobnicate", "p.json"], "unexpected argument '--frobnicate' found"),
        (&["--emit", "java", "p.json"], "invalid value 'java' for '--emit <EMIT>'"),
        (&["p.json"], "the following required arguments were not provided:\n  --emit <EMIT>"),
    ];
    for (args, message) in cases {
        let out = codegen(args, dir.path());
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = stderr(&out);
        assert!(err.contains(message), "{args:?}: {err}");
        assert!(err.contains("For more information, try '--help'."), "{args:?}: {err}");
    }
}

/// The hostile corpus (tests/hostile) through the real binary on a 1 MiB stack: an error line
/// naming the file, or a report, never an abort.
#[cfg(unix)]
#[test]
fn hostile_inputs_get_an_error_not_a_crash() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/hostile/policy-json");
    let mut seen = 0;
    for entry in std::fs::read_dir(&corpus).unwrap() {
        let path = entry.unwrap().path();
        for mode in ["--report", "--emit c --single-header -o -", "--emit rust -o -"] {
            let command = format!("ulimit -s 1024 && exec \"$0\" {mode} \"$1\"");
            let out = Command::new("sh")
                .args(["-c", &command, env!("CARGO_BIN_EXE_dsp-codegen"), path.to_str().unwrap()])
                .output()
                .unwrap();
            let err = stderr(&out);
            match out.status.code() {
                Some(0) => {}
                Some(1) => {
                    assert_eq!(err.lines().count(), 1, "{}: {err}", path.display());
                    assert!(err.contains(path.file_name().unwrap().to_str().unwrap()), "{}: {err}", path.display());
                    assert!(err.len() < 400, "{}: an error line of {} bytes", path.display(), err.len());
                }
                other => panic!("{} {mode}: exit {other:?} (a signal): {err}", path.display()),
            }
        }
        seen += 1;
    }
    assert!(seen >= 10, "the corpus has {seen} files");
}

#[test]
fn deep_and_long_infix_is_refused_where_the_limit_is_passed() {
    let dir = policy_dir();
    let d = dir.path();
    let cases = [
        (
            "parens.json",
            format!("{}s1{}", "(".repeat(13_000), ")".repeat(13_000)),
            "at character 1024: nested deeper than 1024 levels",
        ),
        ("minus.json", format!("{}s1", "-".repeat(50_000)), "at character 1024: nested deeper than 1024 levels"),
        ("sum.json", vec!["s1"; 100_000].join(" + "), "more than 4096 terms, the most a program has"),
    ];
    for (name, infix, message) in cases {
        let policy =
            serde_json::json!({"observation_size": 1, "action_bounds": [[-1, 1]], "actions": [{"infix": infix}]});
        std::fs::write(d.join(name), policy.to_string()).unwrap();
        let out = codegen(&["--report", name], d);
        assert_eq!(out.status.code(), Some(1), "{name}: {}", stderr(&out));
        assert!(stderr(&out).contains(message), "{name}: {}", stderr(&out));
    }
}

/// Output files get the umask's mode like any other new file (not a temporary file's 0600),
/// keep their mode when rewritten, and a symbolic link is written through.
#[cfg(unix)]
#[test]
fn outputs_follow_the_umask_and_write_through_links() {
    use std::os::unix::fs::PermissionsExt;
    let dir = policy_dir();
    let d = dir.path();
    let out = Command::new("sh")
        .args([
            "-c",
            "umask 022 && exec \"$0\" --emit bytecode -o fresh.dspb p.json",
            env!("CARGO_BIN_EXE_dsp-codegen"),
        ])
        .current_dir(d)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(std::fs::metadata(d.join("fresh.dspb")).unwrap().permissions().mode() & 0o777, 0o644);

    std::fs::create_dir(d.join("firmware")).unwrap();
    std::fs::write(d.join("firmware/policy.h"), "old").unwrap();
    std::os::unix::fs::symlink("firmware/policy.h", d.join("linked.h")).unwrap();
    let out = codegen(&["--emit", "c", "--single-header", "-o", "linked.h", "p.json"], d);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(std::fs::symlink_metadata(d.join("linked.h")).unwrap().file_type().is_symlink());
    assert!(std::fs::read_to_string(d.join("firmware/policy.h")).unwrap().contains("policy_act"));
}
