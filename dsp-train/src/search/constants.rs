//! Constant optimization (DSP^o, docs/method.md section 7): the best expression's constants become
//! free parameters, fitted to the closed-loop reward by CMA-ES (gradient-free: the reward is not
//! differentiable).
//!
//! The parametrization gives the optimizer more freedom than the sampled constants alone, as the
//! paper's optimized policies show: the expression's top-level sum `t1 + t2 - t3` becomes
//! `c1*t1 + c2*t2 + c3*t3 + c0` (starting at `c = (1, 1, -1)`, `c0 = 0`), and every constant
//! inside the terms is free as well.

use cmaes::{CMAESOptions, DVector};
use dsp_codegen::{Expr, PolicyFile, Term};
use dsp_runtime::Op;

use crate::env::Registration;
use crate::evaluate::{EvalError, hybrid_returns};
use crate::hybrid::Hybrid;
use crate::remote::Remote;

/// The expression as terms of its top-level sum, with their signs.
#[derive(Clone, Debug, PartialEq)]
struct SumForm {
    /// `(sign, prefix terms)` of each addend.
    addends: Vec<(f64, Vec<Term>)>,
}

/// The subexpression starting at `terms[at]`, and the index just past it.
fn subtree(terms: &[Term], at: usize) -> (&[Term], usize) {
    let mut open = 1usize;
    let mut end = at;
    while open > 0 {
        open = open - 1
            + match terms[end] {
                Term::Op(op) => usize::from(op.arity()),
                _ => 0,
            };
        end += 1;
    }
    (&terms[at..end], end)
}

fn split(terms: &[Term], sign: f64, out: &mut Vec<(f64, Vec<Term>)>) {
    match terms {
        [Term::Op(op @ (Op::Add | Op::Sub)), ..] => {
            let (left, next) = subtree(terms, 1);
            let (right, _) = subtree(terms, next);
            split(left, sign, out);
            split(right, if *op == Op::Sub { -sign } else { sign }, out);
        }
        // `c * t` already carries its coefficient.
        [Term::Op(Op::Mul), Term::Const(c), rest @ ..] => out.push((sign * c, rest.to_vec())),
        _ => out.push((sign, terms.to_vec())),
    }
}

impl SumForm {
    fn of(expr: &Expr) -> SumForm {
        let mut addends = Vec::new();
        split(expr.terms(), 1.0, &mut addends);
        SumForm { addends }
    }

    /// Initial parameters: the signs, the offset 0, then the addends' constants in order.
    fn initial(&self) -> Vec<f64> {
        let mut p: Vec<f64> = self.addends.iter().map(|(s, _)| *s).collect();
        p.push(0.0);
        for (_, t) in &self.addends {
            p.extend(t.iter().filter_map(|t| if let Term::Const(c) = t { Some(*c) } else { None }));
        }
        p
    }

    /// `c1*t1 + c2*t2 + ... + c0` with the constants of the terms replaced by the parameters.
    ///
    /// Left-deep, summing left to right. After the first product, a negative coefficient is
    /// written `- |c|*t` (and a negative offset `- |c0|`), which computes the same bits as
    /// `+ c*t` (negation is exact) and reads better.
    ///
    /// A term that is a bare constant `k` keeps a coefficient of its own, a parameter the offset
    /// could absorb: merging them would start CMA-ES elsewhere and change every fit of such a
    /// sum, the committed policies' among them. The product `c*k` is written as the one constant
    /// it is, which the interpreter's f64 `mul` would compute to the same bits, so the fit scores
    /// the same returns and the policy carries no `mul` of two constants.
    fn build(&self, params: &[f64], n_inputs: usize) -> Option<Expr> {
        if params.iter().any(|p| !p.is_finite()) {
            return None;
        }
        let k = self.addends.len();
        let mut inner = params[k + 1..].iter().copied();
        // Each addend's signed value as the sum joins it: its coefficient, and its terms.
        let mut addends: Vec<(f64, Vec<Term>)> = Vec::with_capacity(k);
        for (i, (_, addend)) in self.addends.iter().enumerate() {
            let mut t = Vec::with_capacity(addend.len() + 2);
            for term in addend {
                t.push(match term {
                    Term::Const(_) => Term::Const(inner.next()?),
                    other => *other,
                });
            }
            let addend = match t[..] {
                [Term::Const(constant)] => {
                    let product = params[i] * constant;
                    if i == 0 { (1.0, vec![Term::Const(product)]) } else { (product, vec![Term::Const(product.abs())]) }
                }
                _ if i == 0 => (1.0, [vec![Term::Op(Op::Mul), Term::Const(params[0])], t].concat()),
                _ => (params[i], [vec![Term::Op(Op::Mul), Term::Const(params[i].abs())], t].concat()),
            };
            addends.push(addend);
        }
        addends.push((params[k], vec![Term::Const(params[k].abs())]));
        // In prefix, `((a + b) - c) + d` is `add sub add a b c d`: the joining ops last to first.
        let mut terms: Vec<Term> = addends[1..]
            .iter()
            .rev()
            .map(|(value, _)| Term::Op(if value.is_sign_negative() { Op::Sub } else { Op::Add }))
            .collect();
        for (_, addend) in addends {
            terms.extend(addend);
        }
        Expr::new(terms, n_inputs).ok()
    }
}

/// The outcome of constant optimization.
#[derive(Clone, Debug)]
pub struct Optimized {
    /// The expressions after optimization, in the order given (the original ones if nothing
    /// improved).
    pub exprs: Vec<Expr>,
    /// Mean return on the optimization episodes before and after.
    pub before: f64,
    /// See `before`: the mean return of `exprs`.
    pub after: f64,
    /// Objective evaluations spent.
    pub evaluations: usize,
    /// Whether the optimized expressions replaced the originals (they must do better).
    pub improved: bool,
}

/// `policy` with the fitted expressions `exprs` as its actions. The fit's sum form writes `add`,
/// `sub` and `mul`, which the library the expressions were searched in may lack: those ops are
/// added to the policy's `library` ([`list_ops_used`]).
pub fn with_fitted(policy: &PolicyFile, exprs: &[Expr]) -> PolicyFile {
    let mut fitted = policy.clone();
    fitted.actions = exprs.to_vec();
    list_ops_used(&mut fitted);
    fitted
}

/// Adds to `policy.library` every op its actions use that it lacks, or the policy.json would not
/// read back: fitted expressions ([`with_fitted`]), a round's fitted or a user's fixed dimension
/// may use ops the search's library has not.
pub fn list_ops_used(policy: &mut PolicyFile) {
    let used: Vec<&'static str> = policy.actions.iter().flat_map(|e| e.ops()).map(|op| op.name()).collect();
    for name in used {
        if !policy.library.iter().any(|n| n == name) {
            policy.library.push(name.to_string());
        }
    }
}

/// The mean return of `policy` over episodes from `seeds` (f64, with `remote`'s processes
/// too), or -inf if it cannot run.
pub fn mean_return_on(
    policy: &PolicyFile,
    registration: &Registration,
    seeds: &[u64],
    remote: Option<&dyn Remote>,
) -> f64 {
    hybrid_mean_return_on(&Hybrid::of_policy(policy), registration, seeds, remote)
}

/// [`mean_return_on`] for a hybrid policy: some dimensions may come from the anchor.
pub fn hybrid_mean_return_on(
    hybrid: &Hybrid,
    registration: &Registration,
    seeds: &[u64],
    remote: Option<&dyn Remote>,
) -> f64 {
    match hybrid_returns(std::slice::from_ref(hybrid), registration, seeds, remote) {
        Ok(returns) => returns[0].iter().sum::<f64>() / seeds.len() as f64,
        Err(_) => f64::NEG_INFINITY,
    }
}

/// Fits the constants of `exprs` together to maximize `score` (the mean return over the fitting
/// episodes of the policy they are part of, [`hybrid_mean_return_on`]): one CMA-ES run over all
/// their parameters, since in a multi-action policy the dimensions interact, and the ones found
/// early were fitted against the anchor, not against each other. A generation's candidates are
/// scored concurrently (the same figures as one at a time: CMA-ES ranks them after all are
/// scored), so `score` may spread their episodes over threads and processes. CMA-ES starts with
/// the relative step `step` (`ConstantOptimization::step`). After every CMA-ES generation
/// `progress` gets the objective evaluations done and returns whether to go on; `None` if it
/// said stop.
pub fn optimize(
    exprs: &[Expr],
    n_inputs: usize,
    score: &(dyn Fn(&[Expr]) -> f64 + Sync),
    evaluations: usize,
    step: f64,
    seed: u64,
    progress: &dyn Fn(usize) -> bool,
) -> Result<Option<Optimized>, EvalError> {
    let forms: Vec<SumForm> = exprs.iter().map(SumForm::of).collect();
    let widths: Vec<usize> = forms.iter().map(|f| f.initial().len()).collect();
    let build = |params: &[f64]| -> Option<Vec<Expr>> {
        let mut at = 0;
        let mut built = Vec::with_capacity(forms.len());
        for (form, &width) in forms.iter().zip(&widths) {
            built.push(form.build(&params[at..at + width], n_inputs)?);
            at += width;
        }
        Some(built)
    };
    let before = score(exprs);
    let start: Vec<f64> = forms.iter().flat_map(|f| f.initial()).collect();
    let unchanged =
        |evaluations| Optimized { exprs: exprs.to_vec(), before, after: before, evaluations, improved: false };
    if start.is_empty() {
        return Ok(Some(unchanged(0)));
    }
    // Search in relative units: parameter i moves by about max(|p_i|, 0.1) per unit step.
    let scales: Vec<f64> = start.iter().map(|p| p.abs().max(0.1)).collect();
    let point = |u: &DVector<f64>| -> Vec<f64> {
        start.iter().zip(&scales).zip(u.iter()).map(|((p, s), u)| p + s * u).collect()
    };
    let objective = |u: &DVector<f64>| -> f64 {
        match build(&point(u)) {
            // CMA-ES minimizes; a policy that cannot be built is as bad as it gets.
            Some(candidate) => {
                let r = score(&candidate);
                if r.is_finite() { -r } else { 1e300 }
            }
            None => 1e300,
        }
    };
    let mut cma = CMAESOptions::new(vec![0.0; start.len()], step)
        .max_function_evals(evaluations)
        .seed(seed)
        .build(objective)
        .map_err(|e| EvalError::Optimizer(format!("{e:?}")))?;
    // `run` stepped by hand, so that progress is seen and a stop is answered per generation.
    loop {
        if cma.next_parallel().is_some() {
            break;
        }
        if !progress(cma.function_evals()) {
            return Ok(None);
        }
    }
    let evaluations_done = cma.function_evals();
    let best = cma.overall_best_individual().and_then(|b| build(&point(&b.point)));
    Ok(Some(match best {
        Some(best) => {
            let after = score(&best);
            if after > before {
                Optimized { exprs: best, before, after, evaluations: evaluations_done, improved: true }
            } else {
                unchanged(evaluations_done)
            }
        }
        None => unchanged(evaluations_done),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expr(text: &str) -> Expr {
        dsp_codegen::infix::parse(text, 4).unwrap()
    }

    #[test]
    fn the_top_level_sum_gets_a_coefficient_per_term_and_an_offset() {
        let form = SumForm::of(&expr("10*s3 + s4 - sin(s1)"));
        assert_eq!(form.addends.len(), 3);
        // `10*s3` brings its own coefficient.
        assert_eq!(form.initial(), [10.0, 1.0, -1.0, 0.0]);
        let rebuilt = form.build(&form.initial(), 4).unwrap();
        assert_eq!(dsp_codegen::infix::print(&rebuilt), "10*s3 + 1*s4 - 1*sin(s1) + 0");
        let moved = form.build(&[9.0, 0.5, -1.0, -0.25], 4).unwrap();
        assert_eq!(dsp_codegen::infix::print(&moved), "9*s3 + 0.5*s4 - 1*sin(s1) - 0.25");
        // Constants inside a term are parameters too.
        let inner = SumForm::of(&expr("sin(2*s1) - s2"));
        assert_eq!(inner.initial(), [1.0, -1.0, 0.0, 2.0]);
    }

    #[test]
    fn a_fit_adds_the_ops_of_its_sum_form_to_the_library() {
        // Searched in a library without `add`: the fitted `c1*t1 + c0` uses it.
        let mut found = PolicyFile::new(None, 4, vec![(-1.0, 1.0)], vec![expr("s1 - s2")]).unwrap();
        found.library = vec!["sub".into(), "mul".into(), "sin".into()];
        let form = SumForm::of(&found.actions[0]);
        let fitted = with_fitted(&found, &[form.build(&[2.0, -1.0, 0.5], 4).unwrap()]);
        assert_eq!(fitted.library, ["sub", "mul", "sin", "add"]);
        PolicyFile::from_json(&fitted.to_json()).unwrap();
    }

    #[test]
    fn a_constant_term_is_written_as_one_constant_that_computes_the_same_bits() {
        let form = SumForm::of(&expr("s1 + 0.1 - s2"));
        assert_eq!(form.initial(), [1.0, 1.0, -1.0, 0.0, 0.1]);
        let params = [0.7, 0.36008934025839723, -1.5, 0.25, 0.9122017056734875];
        let built = form.build(&params, 4).unwrap();
        let product = 0.36008934025839723 * 0.9122017056734875;
        assert_eq!(dsp_codegen::infix::print(&built), format!("0.7*s1 + {product} - 1.5*s2 + 0.25"));
        // A negative product is subtracted; as the first term it stands alone.
        let negative = form.build(&[0.7, -2.0, -1.5, 0.25, 0.1], 4).unwrap();
        assert_eq!(dsp_codegen::infix::print(&negative), "0.7*s1 - 0.2 - 1.5*s2 + 0.25");
        let first = SumForm::of(&expr("0.1 + s1"));
        assert_eq!(
            dsp_codegen::infix::print(&first.build(&[-3.0, 1.0, 0.0, 0.1], 4).unwrap()),
            "-0.30000000000000004 + 1*s1 + 0"
        );
        // The constant `c*k` the interpreter would have computed from `mul c k`, so the returns
        // are the same, bit for bit.
        let as_product = |params: &[f64]| {
            let e =
                expr(&format!("{}*s1 + {}*{} - {}*s2 + {}", params[0], params[1], params[4], -params[2], params[3]));
            runtime_value(&e)
        };
        assert_eq!(runtime_value(&built).to_bits(), as_product(&params).to_bits());
    }

    /// The expression's value at one observation, by the runtime's f64 interpreter.
    fn runtime_value(e: &Expr) -> f64 {
        use crate::rollout::{Controller, RuntimeController};
        let policy = PolicyFile::new(None, 4, vec![(-1e9, 1e9)], vec![e.clone()]).unwrap();
        let bytes = policy.to_bytecode::<f64>().unwrap();
        let mut controller = RuntimeController::new(dsp_runtime::Policy::<f64>::decode(&bytes).unwrap());
        let mut action = [0.0];
        controller.act(&[0.3, -1.7, 0.0, 0.0], 0, &mut action);
        action[0]
    }

    #[test]
    fn a_single_term_is_scaled_and_offset() {
        let form = SumForm::of(&expr("s1/s2"));
        assert_eq!(form.initial(), [1.0, 0.0]);
        assert_eq!(dsp_codegen::infix::print(&form.build(&[3.0, -1.0], 4).unwrap()), "3*(s1/s2) - 1");
    }
}
