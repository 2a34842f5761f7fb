//! The command line, end to end: a short seeded search, evaluation, rollout, resume and
//! interruption, determinism across thread counts, and every error path as one line.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::timeless;

fn dsp_train(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dsp-train")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A search small enough for a test: two iterations, few evaluation episodes.
const TINY: &str = r#"{"budget": 400, "restarts": 2, "evaluation": {"episodes": 20},
    "validation": {"episodes": 20}, "constant_optimization": {"episodes": 5, "evaluations": 40}}"#;

fn tiny_config(dir: &Path) -> PathBuf {
    let path = dir.join("tiny.json");
    std::fs::write(&path, TINY).unwrap();
    path
}

fn search(dir: &Path, out: &str, extra: &[&str]) -> Output {
    let config = tiny_config(dir);
    let out = dir.join(out);
    let mut args =
        vec!["search", "--env", "Pendulum-v0", "--out", out.to_str().unwrap(), "--config", config.to_str().unwrap()];
    // Seed 3 unless the test gives its own.
    if !extra.contains(&"--seed") {
        args.extend_from_slice(&["--seed", "3"]);
    }
    args.extend_from_slice(extra);
    dsp_train(&args)
}

#[test]
fn a_short_search_writes_everything_and_its_policy_evaluates_and_compiles() {
    let dir = tempfile::tempdir().unwrap();
    let out = search(dir.path(), "run", &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = dir.path().join("run");
    for file in [
        "policy.json",
        "config.json",
        "log.csv",
        "hall_of_fame.csv",
        "training.png",
        "checkpoint.bin",
        "front.json",
        "front.csv",
        "front.png",
    ] {
        assert!(run.join(file).exists(), "{file} missing");
    }
    assert!(std::fs::read(run.join("training.png")).unwrap().starts_with(b"\x89PNG"));
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 2 * 2, "{log}");
    assert!(log.starts_with(
        "restart,iteration,expressions,best,quantile,mean,screened,entropy,mean_length,unique,evaluated,seconds"
    ));

    let text = std::fs::read_to_string(run.join("policy.json")).unwrap();
    let policy = dsp_codegen::PolicyFile::from_json(&text).unwrap();
    let provenance = policy.provenance.clone().unwrap();
    assert_eq!(provenance.seed, Some(3));
    assert_eq!(provenance.heldout.as_ref().unwrap().episodes, 20);

    // The evaluation CLI reproduces the held-out figure recorded in the provenance.
    let eval = dsp_train(&["eval", run.join("policy.json").to_str().unwrap(), "--episodes", "20", "--json"]);
    assert!(eval.status.success(), "{}", stderr(&eval));
    let stats: serde_json::Value = serde_json::from_str(stdout(&eval).trim()).unwrap();
    assert_eq!(stats["mean"].as_f64().unwrap().to_bits(), provenance.heldout.unwrap().mean.to_bits());
    let f32_eval =
        dsp_train(&["eval", run.join("policy.json").to_str().unwrap(), "--episodes", "20", "--precision", "f32"]);
    assert!(f32_eval.status.success() && stdout(&f32_eval).contains("f32: 20 episodes"), "{}", stdout(&f32_eval));

    // Codegen reads what the trainer wrote.
    let c = dsp_codegen::emit_c(&policy, &dsp_codegen::COptions::default()).unwrap();
    assert!(c.header.contains("void policy_act(const float obs[3], float act[1]);"));
    assert!(dsp_codegen::emit_rust(&policy, &dsp_codegen::RustOptions::default()).is_ok());
    assert!(policy.to_bytecode::<f32>().is_ok());

    // A rollout as CSV.
    let csv = dir.path().join("episode.csv");
    let r = dsp_train(&[
        "rollout",
        run.join("policy.json").to_str().unwrap(),
        "--seed",
        "7",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", stderr(&r));
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert!(rows.starts_with("step,s1,s2,s3,a1,reward,terminated,truncated\n"));
    assert_eq!(rows.lines().count(), 201);
}

#[test]
fn the_policy_does_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    assert!(search(dir.path(), "one", &["--threads", "1"]).status.success());
    assert!(search(dir.path(), "two", &["--threads", "2"]).status.success());
    assert_eq!(timeless(&dir.path().join("one/policy.json")), timeless(&dir.path().join("two/policy.json")));
}

/// Rescoring the kept samples on more episodes (`rescore`) keeps the search deterministic
/// across thread counts, changes what it learns from, and is recorded with the configuration.
#[test]
fn a_rescored_search_does_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("rescore.json");
    let mut rescored: serde_json::Value = serde_json::from_str(TINY).unwrap();
    rescored["rescore"] = serde_json::json!({"episodes": 5});
    std::fs::write(&config, rescored.to_string()).unwrap();
    for threads in ["1", "2"] {
        let out = dir.path().join(threads);
        let args =
            ["search", "--env", "Pendulum-v0", "--out", out.to_str().unwrap(), "--config", config.to_str().unwrap()];
        let o = dsp_train(&[&args[..], &["--seed", "3", "--threads", threads]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let (one, two) = (dir.path().join("1"), dir.path().join("2"));
    assert_eq!(timeless(&one.join("policy.json")), timeless(&two.join("policy.json")));
    let policy: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(one.join("policy.json")).unwrap()).unwrap();
    assert_eq!(policy["provenance"]["config"]["rescore"]["episodes"], 5);
    // The same search without it takes another gradient step: its second batch differs (the
    // first is sampled before any step).
    assert!(search(dir.path(), "plain", &[]).status.success());
    let entropies = |run: &Path| -> Vec<String> {
        let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
        let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
        let column = header.iter().position(|h| *h == "entropy").unwrap();
        // Restart 0's iterations 1 and 2.
        let rows = log.lines().skip(1).filter(|row| row.starts_with("0,")).take(2);
        rows.map(|row| row.split(',').nth(column).unwrap().to_string()).collect()
    };
    let (rescored, plain) = (entropies(&one), entropies(&dir.path().join("plain")));
    assert_eq!(rescored[0], plain[0]);
    assert_ne!(rescored[1], plain[1]);
}

#[test]
fn a_resumed_search_ends_where_an_uninterrupted_one_does() {
    let dir = tempfile::tempdir().unwrap();
    assert!(search(dir.path(), "whole", &["--budget", "600"]).status.success());
    assert!(search(dir.path(), "parts", &["--budget", "200"]).status.success());
    let parts = dir.path().join("parts");
    let resumed = dsp_train(&["search", "--resume", parts.to_str().unwrap(), "--budget", "600"]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert_eq!(timeless(&dir.path().join("whole/policy.json")), timeless(&parts.join("policy.json")));
}

#[test]
fn ctrl_c_keeps_the_best_policy_so_far_and_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path());
    let out = dir.path().join("run");
    let child = Command::new(env!("CARGO_BIN_EXE_dsp-train"))
        .args([
            "search",
            "--env",
            "Pendulum-v0",
            "--out",
            out.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
            "--budget",
            "200000",
            "--restarts",
            "1",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first checkpoint, then interrupt.
    let start = std::time::Instant::now();
    while !out.join("checkpoint.bin").exists() {
        assert!(start.elapsed().as_secs() < 60, "no checkpoint appeared");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let status = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(status.success());
    let output = child.wait_with_output().unwrap();
    // Not a success: `search && dsp-codegen ...` must not go on with a partial policy.
    assert_eq!(output.status.code(), Some(130), "{}", stderr(&output));
    let text = std::fs::read_to_string(out.join("policy.json")).unwrap();
    assert!(text.contains("\"interrupted\": true"), "{text}");
    assert!(dsp_codegen::PolicyFile::from_json(&text).is_ok());
    assert!(stderr(&output).contains("--resume"), "{}", stderr(&output));
}

#[test]
fn envs_lists_every_environment_with_its_sizes() {
    let out = dsp_train(&["envs"]);
    assert!(out.status.success());
    let text = stdout(&out);
    for id in [
        "CartPoleContinuous-v0",
        "MountainCarContinuous-v0",
        "gymnasium-1:MountainCarContinuous-v0",
        "Pendulum-v0",
        "Pendulum-v1",
        "LunarLanderContinuous-v2",
        "BipedalWalker-v3",
    ] {
        assert!(text.lines().any(|l| l.starts_with(id)), "{id} missing from:\n{text}");
    }
    assert!(text.lines().any(|l| l.starts_with("Pendulum-v0") && l.contains("[-2, 2]")), "{text}");
}

#[test]
fn eval_takes_expressions_too() {
    let out = dsp_train(&["eval", "--env", "Pendulum-v0", "--expr", "-2*s2 - (8*s2 + 2*s3)/s1", "--episodes", "10"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("a1 = -2*s2 - (8*s2 + 2*s3)/s1"), "{}", stdout(&out));
}

#[test]
fn eval_writes_each_episode_as_a_row() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("episodes.csv");
    let policy = ["eval", "--env", "CartPoleContinuous-v0", "--expr", "s3"];
    let args =
        [&policy[..], &["--episodes", "4", "--first-seed", "5", "--json", "--csv", csv.to_str().unwrap()]].concat();
    let out = dsp_train(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let stats: serde_json::Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("seed,return,steps,terminated"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.iter().map(|r| r[0]).collect::<Vec<_>>(), ["5", "6", "7", "8"]);
    let returns: Vec<f64> = rows.iter().map(|r| r[1].parse().unwrap()).collect();
    // The rows are the episodes the statistics are of: their mean, summed in seed order.
    assert_eq!((returns.iter().sum::<f64>() / 4.0).to_bits(), stats["mean"].as_f64().unwrap().to_bits());
    // Four different returns, so that a row in the wrong place would show.
    assert!(returns.iter().enumerate().all(|(i, r)| !returns[..i].contains(r)), "{text}");
    for row in &rows {
        // `a = s3` lets the pole fall: every episode ends early, one point per step.
        assert_eq!(row[3], "true", "{text}");
        assert_eq!(row[1].parse::<f64>().unwrap(), row[2].parse::<f64>().unwrap(), "{text}");
    }
    // A row is its seed's episode alone.
    let one = dsp_train(&[&policy[..], &["--episodes", "1", "--first-seed", "6", "--json"]].concat());
    assert!(one.status.success(), "{}", stderr(&one));
    let alone: serde_json::Value = serde_json::from_str(stdout(&one).trim()).unwrap();
    assert_eq!(alone["mean"].as_f64().unwrap().to_bits(), returns[1].to_bits());
}

#[test]
fn errors_are_one_line_with_a_non_zero_exit() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let write = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_string_lossy().into_owned()
    };
    let bad_key = write("bad_key.json", r#"{"batch_sise": 10}"#);
    let bad_value = write("bad_value.json", r#"{"epsilon": 2}"#);
    let bad_type = write("bad_type.json", r#"{"prior": {"max_length": "long"}}"#);
    let cartpole = write("cartpole.json", r#"{"env": "CartPoleContinuous-v0", "actions": [{"infix": "10*s3 + s4"}]}"#);
    let broken = write("broken.json", r#"{"env": "Pendulum-v0", "actions": [{"infix": "s1 +"}]}"#);
    let episodes = write("episodes.json", r#"{"evaluation": {"episodes": 1000000000000}}"#);
    let seed = write("seed.json", r#"{"train_seed": 18446744073709551610}"#);
    let array = write("array.json", "[7, 1, 2000]");
    let op = write("op.json", r#"{"library": {"ops": ["add", "pow"]}}"#);
    let stall = write("stall.json", r#"{"stall": {"window": 0, "min_return": 1}}"#);
    let warm = write("warm.json", r#"{"warm_start": {"enabled": true}}"#);
    let file_in_the_way = write("file", "");
    let out = d.join("out").to_string_lossy().into_owned();
    let blocked = format!("{file_in_the_way}/sub");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["search", "--env", "Nope-v0", "--out", &out],
            "dsp-train: unknown environment \"Nope-v0\"; known: CartPoleContinuous-v0, ",
        ),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &bad_key],
            "bad_key.json: batch_sise: unknown key; known keys here: seed, restarts, budget, batch_size",
        ),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &bad_value],
            "dsp-train: config: epsilon: 2: must be in (0, 1]",
        ),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &bad_type],
            "bad_type.json: prior.max_length: invalid type: string \"long\"",
        ),
        (vec!["search", "--env", "Pendulum-v0", "--out", &blocked], "file/sub"),
        (
            vec!["eval", &cartpole, "--env", "Pendulum-v0"],
            "the policy reads 4 inputs and writes 1 actions; Pendulum-v0 has 3 observations and 1 actions",
        ),
        (
            vec!["eval", &broken],
            "broken.json: actions[0].infix: at character 4: expression ends where an operand was expected",
        ),
        (
            vec!["eval", "--env", "Pendulum-v0", "--expr", "s1", "--expr", "s2"],
            "Pendulum-v0 has 1 action dimensions: give --expr once for each",
        ),
        (
            vec!["eval", "--env", "Pendulum-v0", "--expr", "s9"],
            "--expr 1 \"s9\": at character 0: s9: the observation has 3 values",
        ),
        (vec!["eval", "missing.json"], "missing.json: No such file or directory"),
        (
            vec!["eval", "--env", "Pendulum-v0", "--expr", "s1", "--csv", "no/such/dir/episodes.csv"],
            "--csv no/such/dir/episodes.csv: no such directory no/such/dir",
        ),
        (vec!["eval", "--env", "Pendulum-v0", "--expr", "s1", "--csv", "."], "--csv .: is a directory"),
        (vec!["search", "--resume", d.to_str().unwrap()], "config.json: No such file or directory"),
        // Counts and seeds beyond their limits, refused before anything is written.
        (
            vec!["eval", "--env", "Pendulum-v0", "--expr", "s1", "--episodes", "1000000000000"],
            "--episodes 1000000000000: must be 1 to 10000000",
        ),
        (
            vec![
                "eval",
                "--env",
                "Pendulum-v0",
                "--expr",
                "s1",
                "--first-seed",
                "18446744073709551615",
                "--episodes",
                "3",
            ],
            "--first-seed: 18446744073709551615: 3 seeds from here pass 2^64 - 1",
        ),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--restarts", "1000000000"],
            "config: restarts: 1000000000: must be 1 to 1024",
        ),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &episodes],
            "config: evaluation.episodes: 1000000000000: must be 1 to 10000000",
        ),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &seed],
            "config: train_seed: 18446744073709551610: 400 seeds from here pass 2^64 - 1",
        ),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &array],
            "array.json: .: a config is a JSON object of named fields, not an array",
        ),
        (vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &op], "config: library: unknown op \"pow\""),
        (vec!["search", "--env", "Pendulum-v0", "--out", &out, "--threads", "0"], "--threads 0: give at least 1"),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &stall],
            "config: stall.window: 0: must be 1 to 1000000",
        ),
        (
            vec!["search", "--env", "Pendulum-v0", "--out", &out, "--config", &warm],
            "config: warm_start.enabled: a warm start imitates the anchor, but the search has none",
        ),
        (vec!["bench", "--env", "Nope-v0"], "unknown environment"),
        (vec!["bench", "--env", "Pendulum-v0", "--config", &stall], "config: stall.window: 0: must be 1 to 1000000"),
        (vec!["bench", "--env", "Pendulum-v0", "--config", &array], "array.json: .: a config is a JSON object"),
        (vec!["bench", "--env", "Pendulum-v0", "--threads", "0"], "--threads 0: give at least 1"),
        (
            vec!["bench", "--env", "Pendulum-v0", "--order", "2"],
            "config: anchoring.order: dimension 2: Pendulum-v0 has dimensions 1 to 1",
        ),
        (
            vec!["refit", "--env", "Pendulum-v0", "--expr", "s1", "-o", &out, "--config", &bad_value],
            "dsp-train: config: epsilon: 2: must be in (0, 1]",
        ),
        (
            vec!["refit", &cartpole, "--env", "Pendulum-v0", "-o", &out],
            "the policy reads 4 inputs and writes 1 actions; Pendulum-v0 has 3 observations and 1 actions",
        ),
        (
            vec!["refit", "--env", "Pendulum-v0", "--expr", "s1", "-o", &out, "--evaluations", "0"],
            "config: constant_optimization: episodes and evaluations must be at least 1",
        ),
        (
            vec!["refit", "--env", "Pendulum-v0", "--expr", "s1", "-o", &out, "--step", "0"],
            "config: constant_optimization.step: 0: must be above 0 and at most 10",
        ),
        // The output is checked before the fit, which can take minutes.
        (
            vec!["refit", "--env", "Pendulum-v0", "--expr", "s1", "-o", "no/such/dir/policy.json"],
            "--output no/such/dir/policy.json: no such directory no/such/dir",
        ),
        (vec!["refit", "--env", "Pendulum-v0", "--expr", "s1", "-o", "."], "--output .: is a directory"),
        // So is the phase portrait's, before the grid is simulated.
        (
            vec!["stability", "--env", "Pendulum-v0", "--expr", "s1", "--portrait", "no/such/dir/p.png"],
            "--portrait no/such/dir/p.png: no such directory no/such/dir",
        ),
        (vec!["stability", "--env", "Pendulum-v0", "--expr", "s1", "--portrait", "."], "--portrait .: is a directory"),
    ];
    for (args, message) in cases {
        let o = dsp_train(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        let e = stderr(&o);
        assert_eq!(e.lines().count(), 1, "{args:?}: {e}");
        assert!(e.contains(message), "{args:?}: {e}");
    }
    assert!(!d.join("out").exists(), "a failed search left an output directory");
}

/// The bench runs the first round of the configuration it is given, and says which round and
/// under which stall rule.
#[test]
fn the_bench_measures_the_configured_round() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("stall.json");
    std::fs::write(&config, r#"{"stall": {"window": 50, "min_return": -500}}"#).unwrap();
    let o = dsp_train(&["bench", "--env", "Pendulum-v0", "--threads", "1", "--config", config.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("Pendulum-v0 on 1 thread(s)"), "{text}");
    assert!(
        text.contains("round                      a1 searched; stall rule: window 50, min return -500\n"),
        "{text}"
    );
}

/// The bench of a multi-action environment runs the round `--order` and `--fix` make first.
#[cfg(feature = "box2d")]
#[test]
fn the_bench_runs_the_round_of_the_first_dimension_in_the_order() {
    let o = dsp_train(&["bench", "--env", "LunarLanderContinuous-v2", "--order", "2", "--fix", "1=-s4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("round                      a2 searched, with a1 = -s4\n"), "{text}");
    let o = dsp_train(&["bench", "--env", "LunarLanderContinuous-v2", "--order", "2,1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("a2 searched, with a1 = anchor\n"), "{}", stdout(&o));
}

/// A round with a budget of its own (`--budget DIM=N`, `anchoring.budgets`) runs to it; the
/// policy's provenance holds the search's configuration; on resume, a raised `--budget` that
/// could only reach such a round is refused, and `--budget DIM=N` raises the round itself if it
/// is still to come or the last one, never below what it was.
#[cfg(feature = "box2d")]
#[test]
fn a_round_with_its_own_budget_runs_to_it() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.json");
    std::fs::write(
        &config,
        r#"{"budget": 200, "restarts": 1, "evaluation": {"episodes": 5},
            "validation": {"episodes": 2}, "constant_optimization": {"episodes": 2, "evaluations": 10}}"#,
    )
    .unwrap();
    let out = dir.path().join("out");
    let o = dsp_train(&[
        "search",
        "--env",
        "LunarLanderContinuous-v2",
        "--out",
        out.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--budget",
        "2=400",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = |round: &str| std::fs::read_to_string(out.join(round).join("log.csv")).unwrap().lines().count() - 1;
    assert_eq!((rows("round-1-a1"), rows("round-2-a2")), (1, 2));
    let provenance = || -> serde_json::Value {
        let policy: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("policy.json")).unwrap()).unwrap();
        policy["provenance"]["config"].clone()
    };
    assert_eq!(provenance()["budget"], 200);
    assert_eq!(provenance()["anchoring"]["budgets"]["2"], 400);
    let resume = |budgets: &[&str]| {
        let mut args = vec!["search", "--resume", out.to_str().unwrap()];
        for b in budgets {
            args.extend(["--budget", b]);
        }
        dsp_train(&args)
    };
    let refused = |o: &std::process::Output, message: &str| {
        assert_eq!(o.status.code(), Some(1), "{}", stderr(o));
        assert!(stderr(o).contains(message), "{}", stderr(o));
    };
    refused(
        &resume(&["600"]),
        "has a budget of its own (400, anchoring.budgets), so a raised budget has nothing to search; raise that one with --budget 2=N",
    );
    refused(&resume(&["1=400"]), "--budget 1=400: the round of dimension 1 is recorded");
    refused(
        &resume(&["2=200"]),
        "--budget 2=200: a resumed search's budgets can only be raised, and that round runs to 400",
    );
    refused(&resume(&["2=600", "2=800"]), "dimension 2's budget is given twice");
    let again = resume(&[]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(stdout(&again).contains("is finished (policy.json); raise --budget 2=N"), "{}", stdout(&again));
    // The last round continues to its raised budget; the first stays as recorded.
    let raised = resume(&["2=600"]);
    assert!(raised.status.success(), "{}", stderr(&raised));
    assert_eq!((rows("round-1-a1"), rows("round-2-a2")), (1, 3));
    assert_eq!(provenance()["anchoring"]["budgets"]["2"], 600);
}

/// Multi-action: the anchoring rounds through the command line, on LunarLander. A search
/// resumed after its first round (the second round's files removed) ends where the whole one
/// did.
#[cfg(feature = "box2d")]
#[test]
fn a_two_action_search_records_its_rounds_and_resumes_after_one() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.json");
    std::fs::write(
        &config,
        r#"{"budget": 200, "restarts": 1, "evaluation": {"episodes": 5},
            "validation": {"episodes": 2}, "constant_optimization": {"episodes": 2, "evaluations": 10}}"#,
    )
    .unwrap();
    let run = |out: &Path| {
        let o = dsp_train(&[
            "search",
            "--env",
            "LunarLanderContinuous-v2",
            "--out",
            out.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        o
    };
    let whole = dir.path().join("whole");
    let o = run(&whole);
    assert!(stdout(&o).contains("round 2/2: a2 = "), "{}", stdout(&o));
    let rounds: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(whole.join("rounds.json")).unwrap()).unwrap();
    assert_eq!(rounds.as_array().unwrap().len(), 2);
    assert!(rounds[0]["policy"].as_str().unwrap().ends_with("a2 = anchor"), "{rounds}");
    assert_eq!(rounds[0]["heldout"]["episodes"], 5);
    for round in ["round-1-a1", "round-2-a2"] {
        assert!(whole.join(round).join("checkpoint.bin").exists(), "{round}");
        assert!(whole.join(round).join("hall_of_fame.csv").exists(), "{round}");
        assert!(whole.join(round).join("front.json").exists(), "{round}");
    }
    assert_eq!(rounds[1]["validation"]["episodes"], 2, "{rounds}");
    // Any member of round 1's front, completed by the finished policy's second dimension.
    let picked = dir.path().join("picked.json");
    let pick =
        dsp_train(&["front", whole.to_str().unwrap(), "--round", "1", "--pick", "1", "-o", picked.to_str().unwrap()]);
    assert!(pick.status.success(), "{}", stderr(&pick));
    assert_eq!(
        dsp_codegen::PolicyFile::from_json(&std::fs::read_to_string(&picked).unwrap()).unwrap().actions.len(),
        2
    );
    let ambiguous = dsp_train(&["front", whole.to_str().unwrap(), "--pick", "1", "-o", picked.to_str().unwrap()]);
    assert!(!ambiguous.status.success() && stderr(&ambiguous).contains("--round"), "{}", stderr(&ambiguous));
    let policy =
        dsp_codegen::PolicyFile::from_json(&std::fs::read_to_string(whole.join("policy.json")).unwrap()).unwrap();
    assert_eq!(policy.actions.len(), 2);

    // The same search stopped after round 1: only round 1's record and files.
    let parts = dir.path().join("parts");
    run(&parts);
    std::fs::remove_dir_all(parts.join("round-2-a2")).unwrap();
    std::fs::remove_file(parts.join("policy.json")).unwrap();
    let mut first: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(parts.join("rounds.json")).unwrap()).unwrap();
    first.truncate(1);
    std::fs::write(parts.join("rounds.json"), serde_json::to_string(&first).unwrap()).unwrap();
    let resumed = dsp_train(&["search", "--resume", parts.to_str().unwrap()]);
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert!(!stdout(&resumed).contains("round 1/2: a1"), "round 1 ran again: {}", stdout(&resumed));
    assert_eq!(timeless(&whole.join("policy.json")), timeless(&parts.join("policy.json")));

    let bad = dsp_train(&["search", "--env", "LunarLanderContinuous-v2", "--out", "unused", "--order", "1,1"]);
    assert!(!bad.status.success());
    assert!(stderr(&bad).contains("anchoring.order: dimension 1 appears twice"), "{}", stderr(&bad));
}

// Reliability: hostile input, reused run directories, signals, resource limits.

/// Runs dsp-train through `sh -c "$prelude && exec dsp-train ARGS"` (a umask, a stack limit).
fn dsp_train_with(prelude: &str, args: &[&str]) -> Output {
    let command = format!("{prelude} && exec \"$0\" \"$@\"");
    Command::new("sh").arg("-c").arg(command).arg(env!("CARGO_BIN_EXE_dsp-train")).args(args).output().unwrap()
}

fn failure(o: &Output) -> String {
    assert_eq!(o.status.code(), Some(1), "expected a failure: {}{}", stdout(o), stderr(o));
    let e = stderr(o);
    assert_eq!(e.lines().count(), 1, "{e}");
    e
}

#[test]
fn usage_errors_print_clap_message_naming_the_argument_and_exit_2() {
    let cases: [(&[&str], &str); 3] = [
        (&["search", "--env", "Pendulum-v0"], "the following required arguments were not provided:\n  --out <OUT>"),
        (&["search", "--frobnicate"], "unexpected argument '--frobnicate' found"),
        // A negative number is a bad value, not an unknown flag.
        (&["search", "--env", "Pendulum-v0", "--out", "x", "--seed", "-1"], "invalid value '-1' for '--seed <SEED>'"),
    ];
    for (args, message) in cases {
        let o = dsp_train(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(stderr(&o).contains(message), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn a_run_directory_is_not_reused_without_force_and_force_starts_clean() {
    let dir = tempfile::tempdir().unwrap();
    assert!(search(dir.path(), "run", &["--budget", "200"]).status.success());
    let run = dir.path().join("run");
    let config_before = std::fs::read(run.join("config.json")).unwrap();
    let e = failure(&search(dir.path(), "run", &["--seed", "4", "--budget", "200"]));
    assert!(e.contains("holds a search already: --resume it, or give --force"), "{e}");
    assert_eq!(std::fs::read(run.join("config.json")).unwrap(), config_before, "config.json was touched");

    // Other files in the way: refused too, and kept by --force.
    std::fs::write(run.join("notes.txt"), "mine").unwrap();
    let forced = search(dir.path(), "run", &["--seed", "4", "--budget", "200", "--force"]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert_eq!(std::fs::read_to_string(run.join("notes.txt")).unwrap(), "mine");
    let policy = std::fs::read_to_string(run.join("policy.json")).unwrap();
    assert!(policy.contains("\"seed\": 4"), "{policy}");
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    assert!(failure(&search(dir.path(), "other", &[])).contains("is not empty (notes.txt): give --force"));
}

#[test]
fn a_checkpoint_resumes_only_under_the_configuration_it_was_written_with() {
    let dir = tempfile::tempdir().unwrap();
    assert!(search(dir.path(), "a", &["--budget", "200"]).status.success());
    assert!(search(dir.path(), "b", &["--budget", "200", "--seed", "5"]).status.success());
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    // Another run's checkpoint.
    std::fs::copy(b.join("checkpoint.bin"), a.join("checkpoint.bin")).unwrap();
    let e = failure(&dsp_train(&["search", "--resume", a.to_str().unwrap(), "--budget", "400"]));
    assert!(e.contains("checkpoint.bin: written under another configuration than config.json's"), "{e}");
    // A config.json edited by hand to another environment.
    let text = std::fs::read_to_string(b.join("config.json")).unwrap();
    std::fs::write(b.join("config.json"), text.replace("Pendulum-v0", "MountainCarContinuous-v0")).unwrap();
    let e = failure(&dsp_train(&["search", "--resume", b.to_str().unwrap(), "--budget", "400"]));
    assert!(e.contains("config.json: its content no longer matches the fingerprint"), "{e}");
}

#[test]
fn resume_refuses_flags_that_change_the_search_and_writes_nothing_then() {
    let dir = tempfile::tempdir().unwrap();
    assert!(search(dir.path(), "run", &["--budget", "200"]).status.success());
    let run = dir.path().join("run");
    let before = std::fs::read(run.join("config.json")).unwrap();
    let path = run.to_str().unwrap();
    let cases: [(&[&str], &str); 4] = [
        (&["--seed", "99"], "--seed 99: a resumed search keeps its configuration (--seed 3)"),
        (&["--restarts", "1"], "--restarts 1: a resumed search keeps its configuration (--restarts 2)"),
        (&["--budget", "100"], "--budget 100: a resumed search's budget can only be raised (it is 200)"),
        (&["--no-constant-optimization"], "--no-constant-optimization: a resumed search keeps its configuration"),
    ];
    for (flags, message) in cases {
        let mut args = vec!["search", "--resume", path];
        args.extend_from_slice(flags);
        let e = failure(&dsp_train(&args));
        assert!(e.contains(message), "{flags:?}: {e}");
        assert_eq!(std::fs::read(run.join("config.json")).unwrap(), before, "{flags:?} changed config.json");
    }
    // The same seed is no change.
    let same = dsp_train(&["search", "--resume", path, "--seed", "3"]);
    assert!(same.status.success(), "{}", stderr(&same));
}

/// A search in a child process, stderr piped (so progress comes as lines), stopped by `signal`
/// once `ready` shows on stderr.
fn signalled_search(config: &str, signal: &str, ready: &str) -> (Output, PathBuf, tempfile::TempDir) {
    use std::io::{BufRead, BufReader, Read};
    let dir = tempfile::tempdir().unwrap();
    let config_path = dir.path().join("config.json");
    std::fs::write(&config_path, config).unwrap();
    let out = dir.path().join("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_dsp-train"))
        .args(["search", "--env", "Pendulum-v0", "--out", out.to_str().unwrap(), "--config"])
        .arg(&config_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap());
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        assert!(lines.read_line(&mut line).unwrap() > 0, "the search ended before {ready:?}: {seen}");
        seen.push_str(&line);
        if line.contains(ready) {
            break;
        }
    }
    assert!(Command::new("kill").args([&format!("-{signal}"), &child.id().to_string()]).status().unwrap().success());
    lines.read_to_string(&mut seen).unwrap();
    let mut output = child.wait_with_output().unwrap();
    output.stderr = seen.into_bytes();
    (output, out, dir)
}

#[test]
fn sigterm_and_sighup_stop_like_ctrl_c_with_the_signal_in_the_exit_status() {
    let config = r#"{"budget": 200000, "restarts": 1, "checkpoint_every": 5}"#;
    for (signal, status) in [("TERM", 143), ("HUP", 129), ("INT", 130)] {
        // Off a terminal, progress is a line per checkpoint.
        let (output, out, _dir) = signalled_search(config, signal, "iteration 5/1000");
        assert_eq!(output.status.code(), Some(status), "{signal}: {}", stderr(&output));
        assert!(stderr(&output).contains(&format!("SIG{signal} received: stopping after this iteration")));
        let text = std::fs::read_to_string(out.join("policy.json")).unwrap();
        assert!(text.contains("\"interrupted\": true"), "{text}");
        assert!(out.join("checkpoint.bin").exists());
    }
}

#[test]
fn a_signal_during_constant_optimization_stops_it_and_keeps_the_expression_found() {
    let config = r#"{"budget": 200, "restarts": 1, "evaluation": {"episodes": 20},
        "constant_optimization": {"episodes": 50, "evaluations": 100000000}}"#;
    let (output, out, _dir) = signalled_search(config, "INT", "constant optimization:");
    assert_eq!(output.status.code(), Some(130), "{}", stderr(&output));
    let text = std::fs::read_to_string(out.join("policy.json")).unwrap();
    assert!(text.contains("\"interrupted\": true"), "{text}");
    assert!(stderr(&output).contains("continue with --resume"), "{}", stderr(&output));
}

/// A finished search whose restarts all stopped early (CartPole solved) has nothing a larger
/// budget could find: a raise is refused and nothing is written.
#[test]
fn a_raised_budget_is_refused_when_every_restart_stopped_early() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("solved.json");
    std::fs::write(
        &config,
        r#"{"restarts": 1, "budget": 60000, "evaluation": {"episodes": 5}, "validation": {"episodes": 5}}"#,
    )
    .unwrap();
    let out = dir.path().join("run");
    let o = dsp_train(&[
        "search",
        "--env",
        "CartPoleContinuous-v0",
        "--out",
        out.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--no-constant-optimization",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert!(log.lines().count() - 1 < 300, "the restart did not stop early: {} iterations", log.lines().count() - 1);
    let before = std::fs::read_to_string(out.join("policy.json")).unwrap();
    let raised = dsp_train(&["search", "--resume", out.to_str().unwrap(), "--budget", "80000"]);
    assert!(failure(&raised).contains("every restart of the last round stopped early"), "{}", stderr(&raised));
    assert_eq!(std::fs::read_to_string(out.join("policy.json")).unwrap(), before);
    assert!(std::fs::read_to_string(out.join("config.json")).unwrap().contains("\"budget\": 60000"));
}

#[test]
fn a_budget_that_is_not_a_whole_number_of_batches_is_rounded_down_and_said() {
    let dir = tempfile::tempdir().unwrap();
    let o = search(dir.path(), "run", &["--budget", "399"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("note: --budget 399 is not a multiple of the batch size 200: it is 200 expressions per restart (1 iterations)"), "{}", stderr(&o));
    let log = std::fs::read_to_string(dir.path().join("run/log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 2, "{log}");
}

#[test]
fn an_error_quotes_only_the_start_of_a_long_expression() {
    let long = format!("{} +", vec!["s1"; 20_000].join(" + "));
    let e = failure(&dsp_train(&["eval", "--env", "Pendulum-v0", "--expr", &long]));
    assert!(e.len() < 300, "{} bytes: {}", e.len(), &e[..200]);
    assert!(e.contains("more characters)"), "{e}");
}

#[cfg(unix)]
#[test]
fn outputs_get_the_umask_mode_and_links_are_written_through() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path());
    let run = dir.path().join("run");
    let o = dsp_train_with(
        "umask 022",
        &[
            "search",
            "--env",
            "Pendulum-v0",
            "--out",
            run.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
            "--budget",
            "200",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    for file in ["policy.json", "config.json", "log.csv", "checkpoint.bin", "training.png"] {
        let mode = std::fs::metadata(run.join(file)).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o644, "{file}: {mode:o}");
    }
    let target = dir.path().join("kept.csv");
    std::fs::write(&target, "").unwrap();
    let link = dir.path().join("episode.csv");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let r = dsp_train(&[
        "rollout",
        run.join("policy.json").to_str().unwrap(),
        "--seed",
        "1",
        "--csv",
        link.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    assert!(std::fs::read_to_string(&target).unwrap().starts_with("step,"));
}

/// The hostile corpus (tests/hostile) through `eval` on a 1 MiB stack: an error, never an abort.
#[cfg(unix)]
#[test]
fn hostile_policies_and_expressions_get_an_error_not_a_crash() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/hostile");
    for entry in std::fs::read_dir(corpus.join("policy-json")).unwrap() {
        let path = entry.unwrap().path();
        let o = dsp_train_with(
            "ulimit -s 1024",
            &["eval", path.to_str().unwrap(), "--env", "Pendulum-v0", "--episodes", "2"],
        );
        assert!(matches!(o.status.code(), Some(0 | 1)), "{}: {:?} {}", path.display(), o.status, stderr(&o));
    }
    for entry in std::fs::read_dir(corpus.join("infix")).unwrap() {
        let path = entry.unwrap().path();
        let text = String::from_utf8_lossy(&std::fs::read(&path).unwrap()).into_owned();
        if text.contains('\0') {
            continue; // an argument cannot hold NUL; the policy.json forms carry it
        }
        let o = dsp_train_with("ulimit -s 1024", &["eval", "--env", "Pendulum-v0", "--expr", &text, "--episodes", "2"]);
        assert!(matches!(o.status.code(), Some(0 | 1)), "{}: {:?} {}", path.display(), o.status, stderr(&o));
        assert!(stderr(&o).len() < 400, "{}: {}", path.display(), stderr(&o));
    }
}

/// `value` without the fields that record when and how long (at any depth).
fn without_times(mut value: serde_json::Value) -> serde_json::Value {
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(map) => {
                map.remove("wall_seconds");
                map.remove("created_unix");
                map.values_mut().for_each(strip);
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut value);
    value
}

/// The refactorings keep what a search finds: this seeded search gives, field for field and bit
/// for bit, the policy.json the code before them wrote (dsp-train/tests/golden, written by
/// commit d51f0bd's binary with these arguments). Configuration fields that code did not have
/// were added to the file since, each with the value that names what it did: `prior.soft_length.form`,
/// `stall` (none) and `warm_start` (off).
#[test]
fn a_seeded_search_writes_the_same_policy_as_before() {
    let dir = tempfile::tempdir().unwrap();
    let out = search(dir.path(), "run", &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let read = |path: &Path| -> serde_json::Value {
        without_times(serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap())
    };
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/pendulum-seed3.policy.json");
    assert_eq!(read(&dir.path().join("run/policy.json")), read(&golden));
}

#[test]
fn resuming_a_finished_search_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    assert!(search(dir.path(), "run", &["--budget", "200"]).status.success());
    let run = dir.path().join("run");
    let before = std::fs::read(run.join("policy.json")).unwrap();
    let again = dsp_train(&["search", "--resume", run.to_str().unwrap()]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(stdout(&again).contains("is finished (policy.json)"), "{}", stdout(&again));
    assert_eq!(std::fs::read(run.join("policy.json")).unwrap(), before);
}

#[cfg(unix)]
#[test]
fn force_keeps_links_and_clears_leftover_temporary_files() {
    let dir = tempfile::tempdir().unwrap();
    assert!(search(dir.path(), "run", &["--budget", "200"]).status.success());
    let run = dir.path().join("run");
    // The policy linked into a firmware tree, and a temporary file an abrupt exit left behind.
    let firmware = dir.path().join("firmware-policy.json");
    std::fs::rename(run.join("policy.json"), &firmware).unwrap();
    std::os::unix::fs::symlink(&firmware, run.join("policy.json")).unwrap();
    std::fs::write(run.join(".tmpAbC123"), "partial").unwrap();
    let forced = search(dir.path(), "run", &["--budget", "200", "--seed", "8", "--force"]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert!(std::fs::symlink_metadata(run.join("policy.json")).unwrap().file_type().is_symlink());
    assert!(std::fs::read_to_string(&firmware).unwrap().contains("\"seed\": 8"));
    assert!(!run.join(".tmpAbC123").exists());
    // A leftover temporary file alone does not make a directory "not empty".
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join(".tmpXyZ789"), "partial").unwrap();
    assert!(search(dir.path(), "other", &["--budget", "200"]).status.success());
}

/// The anchor's weights are bound to the checkpoints, and an anchor file the config names is
/// copied into the run directory like `--anchor`'s.
#[cfg(feature = "box2d")]
#[test]
fn a_changed_anchor_is_refused_on_resume_and_a_config_anchor_is_copied() {
    let dir = tempfile::tempdir().unwrap();
    let anchor_text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("anchors/LunarLanderContinuous-v2.json"))
            .unwrap();
    std::fs::write(dir.path().join("lander-anchor.json"), &anchor_text).unwrap();
    let config = dir.path().join("tiny.json");
    std::fs::write(
        &config,
        r#"{"budget": 200, "restarts": 1, "evaluation": {"episodes": 2},
            "constant_optimization": {"enabled": false}, "anchoring": {"anchor": "lander-anchor.json"}}"#,
    )
    .unwrap();
    let run = dir.path().join("run");
    let o = dsp_train(&[
        "search",
        "--env",
        "LunarLanderContinuous-v2",
        "--out",
        run.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--order",
        "1,2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(run.join("anchor.json")).unwrap(), anchor_text);
    // Another network under the same name.
    let mut anchor: serde_json::Value = serde_json::from_str(&anchor_text).unwrap();
    anchor["max_episode_steps"] = serde_json::json!(999);
    std::fs::write(run.join("anchor.json"), anchor.to_string()).unwrap();
    let resumed = dsp_train(&["search", "--resume", run.to_str().unwrap(), "--budget", "400"]);
    assert_eq!(resumed.status.code(), Some(1), "{}", stderr(&resumed));
    assert!(stderr(&resumed).contains("the configuration or the anchor network changed"), "{}", stderr(&resumed));
}

/// The front: a table with the chosen row marked, and every row a policy that dsp-codegen
/// compiles and whose validation figure `eval` reproduces bit for bit.
#[test]
fn every_front_row_becomes_a_policy_that_scores_as_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let out = search(dir.path(), "run", &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = dir.path().join("run");
    let table = dsp_train(&["front", run.to_str().unwrap(), "--all"]);
    assert!(table.status.success(), "{}", stderr(&table));
    assert!(stdout(&table).contains("* = chosen"), "{}", stdout(&table));
    let front: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("front.json")).unwrap()).unwrap();
    let rows = front["rows"].as_array().unwrap();
    assert!(rows.iter().filter(|r| r["kind"] == "front").count() >= 2, "{front}");
    assert_eq!(rows.iter().filter(|r| r["chosen"] == true).count(), 1, "{front}");
    assert!(std::fs::read(run.join("front.png")).unwrap().starts_with(b"\x89PNG"));
    let episodes = front["validation_episodes"].as_u64().unwrap().to_string();
    let first_seed = front["validation_first_seed"].as_u64().unwrap().to_string();
    for (i, row) in rows.iter().enumerate() {
        let k = (i + 1).to_string();
        let picked = dir.path().join(format!("pick-{k}.json"));
        let pick = dsp_train(&["front", run.to_str().unwrap(), "--pick", &k, "-o", picked.to_str().unwrap()]);
        assert!(pick.status.success(), "{}", stderr(&pick));
        let policy = dsp_codegen::PolicyFile::from_json(&std::fs::read_to_string(&picked).unwrap()).unwrap();
        assert_eq!(policy.formulas()[0], row["expression"].as_str().unwrap());
        assert!(dsp_codegen::emit_c(&policy, &dsp_codegen::COptions::default()).is_ok());
        let eval = dsp_train(&[
            "eval",
            picked.to_str().unwrap(),
            "--episodes",
            &episodes,
            "--first-seed",
            &first_seed,
            "--json",
        ]);
        assert!(eval.status.success(), "{}", stderr(&eval));
        let stats: serde_json::Value = serde_json::from_str(stdout(&eval).trim()).unwrap();
        assert_eq!(stats["mean"].as_f64().unwrap().to_bits(), row["validation"].as_f64().unwrap().to_bits(), "row {k}");
    }
    let beyond = (rows.len() + 1).to_string();
    for k in ["0", beyond.as_str()] {
        let bad = dsp_train(&["front", run.to_str().unwrap(), "--pick", k, "-o", "/dev/null"]);
        assert!(!bad.status.success() && stderr(&bad).contains("has rows 1 to"), "{}", stderr(&bad));
    }
}

/// `--select simplest-within=100` takes the front's simplest member; an unknown rule is a
/// usage error; a resumed search keeps its rule.
#[test]
fn the_selection_rule_picks_from_the_front() {
    let dir = tempfile::tempdir().unwrap();
    let out = search(dir.path(), "simple", &["--select", "simplest-within=100", "--no-constant-optimization"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = dir.path().join("simple");
    let front: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("front.json")).unwrap()).unwrap();
    let rows = front["rows"].as_array().unwrap();
    let simplest = rows.iter().filter(|r| r["kind"] == "front").min_by_key(|r| r["complexity"].as_u64()).unwrap();
    assert_eq!(simplest["chosen"], true, "{front}");
    let policy =
        dsp_codegen::PolicyFile::from_json(&std::fs::read_to_string(run.join("policy.json")).unwrap()).unwrap();
    assert_eq!(policy.formulas()[0], simplest["expression"].as_str().unwrap());
    let validation = &policy.provenance.unwrap().extra["validation"];
    assert_eq!(validation["select"], "simplest-within=100");

    let bad = search(dir.path(), "bad", &["--select", "shortest"]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
    assert!(stderr(&bad).contains("simplest-within=PCT"), "{}", stderr(&bad));
    let changed = dsp_train(&["search", "--resume", run.to_str().unwrap(), "--select", "best"]);
    assert!(!changed.status.success() && stderr(&changed).contains("keeps its configuration"), "{}", stderr(&changed));
}

/// A refit starts from the policy's constants, keeps a fit only if it does better on the
/// fitting and validation episodes, records each refit in the provenance, and does not depend
/// on the thread count.
#[test]
fn a_refit_improves_a_weak_gain_and_records_itself() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let config = d.join("small.json");
    std::fs::write(&config, r#"{"evaluation": {"episodes": 20}, "validation": {"episodes": 20}}"#).unwrap();
    let refit = |input: &[&str], output: &Path, threads: &str| {
        let mut args = vec!["refit"];
        args.extend_from_slice(input);
        let (config, output) = (config.to_str().unwrap(), output.to_str().unwrap());
        args.extend_from_slice(&["-o", output, "--config", config, "--evaluations", "60", "--episodes", "5"]);
        args.extend_from_slice(&["--threads", threads]);
        let out = dsp_train(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        let text = std::fs::read_to_string(output).unwrap();
        (out, dsp_codegen::PolicyFile::from_json(&text).unwrap(), text)
    };
    // A damping gain far too weak to keep the pendulum up.
    let weak = ["--env", "Pendulum-v0", "--expr", "-0.1*s3 - s2"];
    let first = d.join("first.json");
    let (out, policy, text) = refit(&weak, &first, "1");
    assert!(stdout(&out).contains("kept the fitted constants"), "{}", stdout(&out));
    assert_ne!(policy.formulas(), ["-0.1*s3 - s2"]);
    let provenance = policy.provenance.as_ref().unwrap();
    let refits = provenance.extra["refits"].as_array().unwrap();
    assert_eq!(refits.len(), 1);
    let record = &refits[0];
    assert_eq!(record["improved"], true);
    assert_eq!(record["expressions_before"][0], "-0.1*s3 - s2");
    assert_eq!(record["step"], 0.3);
    for (before, after) in [("train_reward_before", "train_reward_after"), ("validation_before", "validation_after")] {
        assert!(record[after].as_f64().unwrap() > record[before].as_f64().unwrap(), "{record}");
    }
    let heldout = provenance.heldout.as_ref().unwrap();
    assert_eq!(heldout.episodes, 20);
    assert!(heldout.mean > provenance.heldout_before_constant_optimization.as_ref().unwrap().mean);
    // The same bits with two threads.
    let (_, _, again) = refit(&weak, &d.join("again.json"), "2");
    assert_eq!(
        without_times(serde_json::from_str(&text).unwrap()),
        without_times(serde_json::from_str(&again).unwrap())
    );
    // A second refit starts from the first's constants and appends its record.
    let (_, second, _) = refit(&[first.to_str().unwrap()], &d.join("second.json"), "2");
    let refits = second.provenance.as_ref().unwrap().extra["refits"].as_array().unwrap().clone();
    assert_eq!(refits.len(), 2);
    assert_eq!(refits[1]["expressions_before"], serde_json::json!(policy.formulas()));
    assert!(refits[1]["validation_after"].as_f64().unwrap() >= refits[1]["validation_before"].as_f64().unwrap());
}

/// A refit of the expression a search found, under the search's configuration, is the search's
/// own last step: the same constants, bit for bit.
#[test]
fn a_refit_of_the_found_expression_repeats_the_searchs_fit() {
    let dir = tempfile::tempdir().unwrap();
    let out = search(dir.path(), "run", &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(dir.path().join("run/policy.json")).unwrap();
    let searched = dsp_codegen::PolicyFile::from_json(&text).unwrap();
    let provenance = searched.provenance.as_ref().unwrap();
    let found = provenance.extra["expressions_found"][0].as_str().unwrap().to_string();
    let config = tiny_config(dir.path());
    let refit = dir.path().join("refit.json");
    let args = ["refit", "--env", "Pendulum-v0", "--expr", &found, "--seed", "3", "--config", config.to_str().unwrap()];
    let out = dsp_train(&[&args[..], &["-o", refit.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let refitted = dsp_codegen::PolicyFile::from_json(&std::fs::read_to_string(&refit).unwrap()).unwrap();
    assert_eq!(refitted.actions, searched.actions, "{found}");
    let record = &refitted.provenance.as_ref().unwrap().extra["refits"][0];
    assert_eq!(record["train_reward_after"], provenance.extra["constant_optimization"]["train_reward_after"]);
}
