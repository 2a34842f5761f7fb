//! `dsp-train stability`: the closed loop's local stability and phase portrait.

use std::path::PathBuf;

use clap::Args;

use super::eval::PolicySource;
use super::{CommandResult, Outcome, files};

#[derive(Args)]
pub struct StabilityArgs {
    #[command(flatten)]
    source: PolicySource,
    /// Print the analysis as JSON.
    #[arg(long)]
    json: bool,
    /// Also simulate a grid of initial conditions and write the phase portrait here (PNG).
    #[arg(long)]
    portrait: Option<PathBuf>,
    /// Cells per side of the portrait's grid.
    #[arg(long, default_value_t = 41, allow_negative_numbers = true)]
    grid: usize,
}

pub fn run(args: StabilityArgs) -> CommandResult {
    use dsp_train::stability::{Eigenvalue, Linearization, Verdict, analyze, phase_portrait};
    let (policy, env_id) = args.source.load()?;
    // The portrait's simulations take a while: a bad path or grid fails before them.
    if let Some(path) = &args.portrait {
        if args.grid < 2 || args.grid > 400 {
            return Err("--grid: must be 2 to 400".into());
        }
        files::check_output_path("--portrait", path)?;
    }
    let a = analyze(&policy, &env_id)?;
    let portrait = match &args.portrait {
        Some(path) => {
            let p = phase_portrait(&policy, &env_id, args.grid)?;
            let marker = (a.equilibrium[if a.equilibrium.len() == 4 { 2 } else { 0 }], 0.0);
            let png = dsp_train::plot::grid_map(
                p.axes[0],
                p.axes[1],
                &p.cells,
                marker,
                p.criterion.split(' ').next().unwrap_or(""),
            );
            files::write_bytes(path, &png)?;
            Some((p, path.clone()))
        }
        None => None,
    };
    let eig = |l: &Linearization| -> Vec<serde_json::Value> {
        l.eigenvalues.iter().map(|e: &Eigenvalue| serde_json::json!([e.re, e.im])).collect()
    };
    if args.json {
        let mut json = serde_json::json!({
            "env": env_id,
            "policy": policy.formulas(),
            "state": dsp_train::stability::Model::state_names(&a.model),
            "equilibrium": a.equilibrium,
            "equilibrium_description": a.equilibrium_description,
            "raw_action": a.raw_action, "action": a.action, "saturated": a.saturated,
            "residual": a.residual,
            "uncontrolled": {"jacobian": a.uncontrolled.jacobian, "eigenvalues": eig(&a.uncontrolled), "verdict": a.uncontrolled.verdict.name()},
            "controlled": {"jacobian": a.controlled.jacobian, "eigenvalues": eig(&a.controlled),
                "verdict": if a.at_equilibrium() { Some(a.controlled.verdict.name()) } else { None }},
        });
        if let Some(s) = &a.shifted {
            json["shifted_equilibrium"] = serde_json::json!({
                "state": s.state, "action": s.action,
                "controlled": {"jacobian": s.controlled.jacobian, "eigenvalues": eig(&s.controlled), "verdict": s.controlled.verdict.name()},
            });
        }
        if let Some((p, path)) = &portrait {
            json["portrait"] = serde_json::json!({"file": path.display().to_string(), "criterion": p.criterion, "fraction": p.fraction()});
        }
        say!("{json}");
        return Ok(Outcome::Done);
    }
    let names = dsp_train::stability::Model::state_names(&a.model);
    say!("{env_id}: a = {}", policy.formulas()[0]);
    let state: Vec<String> = names.iter().zip(&a.equilibrium).map(|(n, v)| format!("{n} = {v:.6}")).collect();
    say!("equilibrium: {} ({})", a.equilibrium_description, state.join(", "));
    say!(
        "action there: {:.6}{}",
        a.action,
        if a.saturated && !a.raw_action.is_finite() {
            format!(
                " (raw {}: not finite, so the action is 0 (docs/semantics.md); the expression has no derivative here, so the linearization is the open loop's and says nothing about the policy's feedback nearby)",
                a.raw_action
            )
        } else if a.saturated {
            format!(
                " (raw {:.6}: saturated, the clip holds it constant so the policy gives no feedback to first order)",
                a.raw_action
            )
        } else {
            String::new()
        }
    );
    if !a.at_equilibrium() {
        say!(
            "note: under the policy this is not an equilibrium (dx/dt = {:?}); the linearization there describes the flow, not stability",
            a.residual
        );
    }
    let show = |label: &str, l: &Linearization, judged: bool| {
        let values: Vec<String> = l
            .eigenvalues
            .iter()
            .map(|e| {
                if e.im == 0.0 {
                    format!("{:.6}", e.re)
                } else {
                    format!("{:.6} {} {:.6}i", e.re, if e.im < 0.0 { '-' } else { '+' }, e.im.abs())
                }
            })
            .collect();
        let verdict = if judged || l.verdict == Verdict::NoDerivative {
            l.verdict.name()
        } else {
            "no verdict: not an equilibrium"
        };
        let values = if values.is_empty() { "none".to_string() } else { values.join(", ") };
        say!("{label:<13} eigenvalues {values}  => {verdict}");
    };
    show("uncontrolled", &a.uncontrolled, true);
    show("with policy", &a.controlled, a.at_equilibrium());
    match &a.shifted {
        Some(s) => {
            let state: Vec<String> = names.iter().zip(&s.state).map(|(n, v)| format!("{n} = {v:.6}")).collect();
            say!("the closed loop's equilibrium nearby: {} (action {:.6})", state.join(", "), s.action);
            show("there", &s.controlled, true);
        }
        None if !a.at_equilibrium() => {
            say!("the closed loop has no equilibrium within 0.5 of it (Newton's method)")
        }
        None => {}
    }
    if let Some((p, path)) = portrait {
        say!(
            "phase portrait: {:.1}% of a {}x{} grid of initial conditions {}; wrote {}",
            100.0 * p.fraction(),
            args.grid,
            args.grid,
            p.criterion,
            path.display()
        );
    }
    Ok(Outcome::Done)
}
