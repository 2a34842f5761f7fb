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

/// The rank-`rank` process of the job under `mpirun` (a child of it), by the rank Open MPI
/// puts in its environment.
fn rank_pid(mpirun: u32, rank: usize) -> Option<u32> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // The parent is the field after the command name's closing parenthesis and the state.
        let parent = stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().nth(1)?.parse::<u32>().ok());
        if parent != Some(mpirun) {
            continue;
        }
        let environ = std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default();
        let wanted = format!("OMPI_COMM_WORLD_RANK={rank}");
        if environ.split(|&b| b == 0).any(|v| v == wanted.as_bytes()) {
            return Some(pid);
        }
    }
    None
}

#[test]
fn a_worker_that_stops_answering_ends_the_run_with_its_checkpoint_kept() {
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("stalled");
    let bin = env!("CARGO_BIN_EXE_dsp-train");
    let mut child = Command::new("mpirun")
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("DSP_MPI_TIMEOUT", "2")
        .args(["--oversubscribe", "-np", "2", bin, "search", "--env", "Pendulum-v0", "--budget", "20000"])
        .args(["--restarts", "1", "--threads", "1", "--no-constant-optimization", "--out", out.to_str().unwrap()])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The first checkpoint is written after 25 of the 100 iterations.
    let started = Instant::now();
    while !out.join("checkpoint.bin").exists() {
        assert!(started.elapsed() < Duration::from_secs(120), "no checkpoint after 2 minutes");
        std::thread::sleep(Duration::from_millis(100));
    }
    let worker = rank_pid(child.id(), 1).expect("rank 1 under mpirun");
    // SIGSTOP: the worker neither answers nor dies, as on a hung node.
    assert!(Command::new("kill").args(["-STOP", &worker.to_string()]).status().unwrap().success());
    let stopped = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if stopped.elapsed() > Duration::from_secs(60) {
            let _ = Command::new("kill").args(["-KILL", &worker.to_string()]).status();
            let _ = child.kill();
            panic!("the run did not end within 60 s of its worker stopping");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let _ = Command::new("kill").args(["-KILL", &worker.to_string()]).status();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(!status.success(), "{stderr}");
    assert!(stderr.contains("rank 1 has not answered for 2 s"), "{stderr}");
    // The checkpoint is whole: a resume on one process continues the search from it, keeping
    // the iterations logged before the stop (their seconds too, which a search started over
    // would not reproduce).
    let before = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert!(before.lines().count() > 1, "{before}");
    let resumed =
        Command::new(bin).args(["search", "--resume", out.to_str().unwrap(), "--threads", "1"]).output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert!(out.join("policy.json").exists());
    let after = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert!(after.starts_with(&before) && after.len() > before.len(), "{before}\n---\n{after}");
}
