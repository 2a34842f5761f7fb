//! The files of a search directory, written atomically: a temporary file in the same
//! directory, then a rename, so an interruption never leaves a half-written file.
//!
//! - `config.json`: the environment and the resolved configuration;
//! - `anchor.json`: the user's anchor file, when one was given;
//! - `rounds.json`: every finished round: the expression fixed, the held-out reward of the
//!   hybrid policy after it, the wall time;
//! - per round (in `round-K-aD/` for a multi-action policy, else at the top):
//!   - `checkpoint.bin`: every restart's state (postcard), to `--resume`;
//!   - `log.csv`: one row per iteration and restart;
//!   - `hall_of_fame.csv`: the best expressions of each restart;
//!   - `training.png`: the training curves;
//! - `policy.json`: the result (written by the caller).

use std::io::Write;
use std::path::{Path, PathBuf};

use dsp_train::config::SearchConfig;
use dsp_train::search::anchoring::RoundRecord;
use dsp_train::search::library::Library;
use dsp_train::search::run::RunState;
use serde::{Deserialize, Serialize};

const CHECKPOINT_FORMAT: &str = "dsp-checkpoint/1";
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";
pub const ANCHOR_FILE: &str = "anchor.json";
pub const ROUNDS_FILE: &str = "rounds.json";

/// The directory of round `k` (from 0), searching dimension `dim` (from 0), of `rounds`.
pub fn round_dir(out: &Path, k: usize, dim: usize, rounds: usize) -> PathBuf {
    if rounds == 1 { out.to_path_buf() } else { out.join(format!("round-{}-a{}", k + 1, dim + 1)) }
}

pub fn write_rounds(dir: &Path, rounds: &[RoundRecord]) -> Result<(), String> {
    let text = serde_json::to_string_pretty(rounds).map_err(|e| e.to_string())?;
    write_text(&dir.join(ROUNDS_FILE), &format!("{text}\n"))
}

/// The finished rounds; none if the search has not finished one.
pub fn read_rounds(dir: &Path) -> Result<Vec<RoundRecord>, String> {
    let path = dir.join(ROUNDS_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(format!("{}: {e}", path.display())),
    }
}

pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let fail = |e: std::io::Error| format!("{}: {e}", path.display());
    let mut file = tempfile::NamedTempFile::new_in(dir).map_err(fail)?;
    file.write_all(bytes).map_err(fail)?;
    file.as_file().sync_all().map_err(fail)?;
    file.persist(path).map_err(|e| fail(e.error))?;
    Ok(())
}

pub fn write_text(path: &Path, text: &str) -> Result<(), String> {
    write_bytes(path, text.as_bytes())
}

#[derive(Serialize, Deserialize)]
struct ConfigFile {
    env: String,
    config: SearchConfig,
}

pub fn write_config(dir: &Path, env: &str, config: &SearchConfig) -> Result<(), String> {
    let text = serde_json::to_string_pretty(&ConfigFile { env: env.to_string(), config: config.clone() })
        .map_err(|e| e.to_string())?;
    write_text(&dir.join("config.json"), &format!("{text}\n"))
}

pub fn read_config(dir: &Path) -> Result<(String, SearchConfig), String> {
    let path = dir.join("config.json");
    let text =
        std::fs::read_to_string(&path).map_err(|e| format!("{}: {e} (is this a search directory?)", path.display()))?;
    let file: ConfigFile = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((file.env, file.config))
}

#[derive(Serialize, Deserialize)]
struct Checkpoint {
    format: String,
    states: Vec<RunState>,
}

pub fn write_checkpoint(dir: &Path, states: &[RunState]) -> Result<(), String> {
    let bytes = postcard::to_stdvec(&Checkpoint { format: CHECKPOINT_FORMAT.into(), states: states.to_vec() })
        .map_err(|e| format!("checkpoint: {e}"))?;
    write_bytes(&dir.join(CHECKPOINT_FILE), &bytes)
}

pub fn read_checkpoint(dir: &Path) -> Result<Vec<RunState>, String> {
    let path = dir.join(CHECKPOINT_FILE);
    let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let checkpoint: Checkpoint =
        postcard::from_bytes(&bytes).map_err(|e| format!("{}: not a dsp checkpoint ({e})", path.display()))?;
    if checkpoint.format != CHECKPOINT_FORMAT {
        return Err(format!("{}: format {:?}, expected {CHECKPOINT_FORMAT:?}", path.display(), checkpoint.format));
    }
    let mut states = checkpoint.states;
    states.sort_by_key(|s| s.restart);
    Ok(states)
}

fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n']) { format!("\"{}\"", text.replace('"', "\"\"")) } else { text.to_string() }
}

/// `log.csv` and `hall_of_fame.csv` from the restarts' states, and `training.png` if `plot`
/// (rendering it is the slow part, so checkpoints skip it).
pub fn write_records(dir: &Path, states: &[RunState], library: &Library, plot: bool) -> Result<(), String> {
    let mut log = String::from(
        "restart,iteration,expressions,best,quantile,mean,screened,entropy,mean_length,unique,evaluated,seconds\n",
    );
    for s in states {
        for l in &s.log {
            log.push_str(&format!(
                "{},{},{},{:?},{:?},{:?},{},{:.6},{:.3},{},{},{:.3}\n",
                s.restart,
                l.iteration,
                l.expressions,
                l.best,
                l.quantile,
                l.mean,
                l.screened,
                l.entropy,
                l.mean_length,
                l.unique,
                l.evaluated,
                l.seconds
            ));
        }
    }
    write_text(&dir.join("log.csv"), &log)?;
    let mut hall = String::from("restart,rank,reward,length,infix,prefix\n");
    for s in states {
        for (rank, e) in s.hall.entries.iter().enumerate() {
            let expr = library.expr(&e.tokens);
            hall.push_str(&format!(
                "{},{},{:?},{},{},{}\n",
                s.restart,
                rank + 1,
                e.reward,
                e.tokens.len(),
                csv_field(&dsp_codegen::infix::print(&expr)),
                csv_field(&expr.prefix_strings().join(" "))
            ));
        }
    }
    write_text(&dir.join("hall_of_fame.csv"), &hall)?;
    if !plot {
        return Ok(());
    }
    let series: Vec<dsp_train::plot::Series> = states
        .iter()
        .flat_map(|s| {
            let points = |f: fn(&dsp_train::search::run::IterationLog) -> f64| {
                s.log.iter().map(|l| (l.expressions as f64, f(l))).filter(|p| p.1.is_finite()).collect::<Vec<_>>()
            };
            [
                dsp_train::plot::Series {
                    label: format!("best {}", s.restart),
                    points: points(|l| l.best),
                    restart: s.restart,
                    style: dsp_train::plot::Style::Solid,
                },
                dsp_train::plot::Series {
                    label: format!("quantile {}", s.restart),
                    points: points(|l| l.quantile),
                    restart: s.restart,
                    style: dsp_train::plot::Style::Faint,
                },
            ]
        })
        .collect();
    let png = dsp_train::plot::line_chart("expressions", "reward", &series);
    write_bytes(&dir.join("training.png"), &png)
}

/// `dsp-train bench`.
pub fn bench(env_id: &str) -> Result<(), String> {
    let figures = dsp_train::bench::run(env_id).map_err(|e| e.to_string())?;
    println!("{figures}");
    Ok(())
}
