//! The distributed search (feature `mpi`): the same seed and configuration give the same
//! policy with one process or several, each of any thread count. Needs `mpirun` (Open MPI).
#![cfg(feature = "mpi")]

mod common;

use std::path::Path;
use std::process::{Command, Output};

use common::timeless;

/// 800 validation episodes per finalist make chunks of episodes, and their replies, of several
/// kilobytes: above Open MPI's eager limit, where a send waits for the matching receive (rank 0
/// must take replies while it sends, or both ranks wait for each other).
const CONFIG: &str = r#"{"budget": 600, "restarts": 2, "evaluation": {"episodes": 20},
    "validation": {"episodes": 800}, "constant_optimization": {"episodes": 5, "evaluations": 40}}"#;

fn search(dir: &Path, out: &str, ranks: Option<usize>, threads: usize) -> Output {
    let config = dir.join("config.json");
    std::fs::write(&config, CONFIG).unwrap();
    let bin = env!("CARGO_BIN_EXE_dsp-train");
    let out = dir.join(out);
    let args = [
        "search",
        "--env",
        "Pendulum-v0",
        "--seed",
        "5",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        &threads.to_string(),
    ];
    let mut command = match ranks {
        Some(n) => {
            let mut c = Command::new("mpirun");
            // Containers run tests as root; more ranks than cores on a 2-core machine.
            c.env("OMPI_ALLOW_RUN_AS_ROOT", "1").env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
            c.args(["--oversubscribe", "-np", &n.to_string(), bin]);
            c
        }
        None => Command::new(bin),
    };
    command.args(args).output().unwrap()
}

#[test]
fn the_policy_does_not_depend_on_the_number_of_processes() {
    let dir = tempfile::tempdir().unwrap();
    let alone = search(dir.path(), "alone", None, 1);
    assert!(alone.status.success(), "{}", String::from_utf8_lossy(&alone.stderr));
    let expected = timeless(&dir.path().join("alone/policy.json"));
    for (ranks, threads) in [(1, 2), (2, 1), (3, 1), (2, 2)] {
        let name = format!("np{ranks}-t{threads}");
        let o = search(dir.path(), &name, Some(ranks), threads);
        assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(timeless(&dir.path().join(&name).join("policy.json")), expected, "{name}");
        // Every worker took a share of both kinds of work: batches, and the episodes of
        // validation, constant optimization and held-out evaluation.
        let report = String::from_utf8_lossy(&o.stderr);
        for rank in 1..ranks {
            let line = report
                .lines()
                .find(|l| l.starts_with(&format!("MPI: rank {rank} scored")))
                .unwrap_or_else(|| panic!("{name}: no report of rank {rank}:\n{report}"));
            let counts: Vec<usize> = line.split(' ').filter_map(|w| w.parse().ok()).collect();
            assert!(counts.len() == 3 && counts[1] > 0 && counts[2] > 0, "{name}: {line}");
        }
    }
}
