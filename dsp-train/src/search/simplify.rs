//! Readable forms of found expressions: constants folded and like terms of sums collected, so
//! that `s2 - s2 - s2 - s3 - s3` reads `-s2 - 2*s3`.
//!
//! A simplified expression rounds differently from the original (it is a different sequence of
//! floating-point operations), so it is a new candidate: the search scores it like any other
//! and keeps it only if it does at least as well (see `Search::finish`).

use dsp_codegen::{Expr, Term};
use dsp_runtime::Op;

/// An expression tree.
#[derive(Clone, Debug, PartialEq)]
enum Node {
    Const(f64),
    Input(u8),
    Apply(Op, Vec<Node>),
}

fn tree(terms: &[Term], at: &mut usize) -> Node {
    let t = terms[*at];
    *at += 1;
    match t {
        Term::Const(c) => Node::Const(c),
        Term::Input(i) => Node::Input(i),
        Term::Op(op) => Node::Apply(op, (0..op.arity()).map(|_| tree(terms, at)).collect()),
    }
}

fn flatten(node: &Node, out: &mut Vec<Term>) {
    match node {
        Node::Const(c) => out.push(Term::Const(*c)),
        Node::Input(i) => out.push(Term::Input(*i)),
        Node::Apply(op, args) => {
            out.push(Term::Op(*op));
            for a in args {
                flatten(a, out);
            }
        }
    }
}

/// Simplifies `expr`, using only `add`, `sub` and `mul` besides the ops it already has.
pub fn simplify(expr: &Expr) -> Expr {
    let root = tree(expr.terms(), &mut 0);
    let simple = node(root);
    let mut terms = Vec::new();
    flatten(&simple, &mut terms);
    // Folding can only leave valid trees; a non-finite fold is never made.
    Expr::new(terms, expr.n_inputs()).unwrap_or_else(|_| expr.clone())
}

/// `expr` with every constant rounded to `digits` significant decimal digits (at least 1).
pub fn round_constants(expr: &Expr, digits: usize) -> Expr {
    let digits = digits.max(1);
    let terms: Vec<Term> = expr
        .terms()
        .iter()
        .map(|t| match *t {
            Term::Const(c) => {
                Term::Const(format!("{c:.*e}", digits - 1).parse::<f64>().ok().filter(|r| r.is_finite()).unwrap_or(c))
            }
            other => other,
        })
        .collect();
    // Only constants change: the tree stays valid.
    Expr::new(terms, expr.n_inputs()).unwrap_or_else(|_| expr.clone())
}

fn node(n: Node) -> Node {
    let Node::Apply(op, args) = n else { return n };
    let args: Vec<Node> = args.into_iter().map(node).collect();
    // Fold an op of constants, when the result is a finite constant.
    if let Some(values) =
        args.iter().map(|a| if let Node::Const(c) = a { Some(*c) } else { None }).collect::<Option<Vec<f64>>>()
    {
        let v = if op.arity() == 1 { op.apply_unary(values[0]) } else { op.apply_binary(values[0], values[1]) };
        if v.is_finite() {
            return Node::Const(v);
        }
    }
    match op {
        Op::Add | Op::Sub => collect_sum(Node::Apply(op, args)),
        Op::Mul => match (&args[0], &args[1]) {
            (Node::Const(c), _) if *c == 1.0 => args[1].clone(),
            (_, Node::Const(c)) if *c == 1.0 => args[0].clone(),
            _ => {
                let (c, t) = coefficient(&Node::Apply(op, args.clone()));
                scaled(c, t)
            }
        },
        _ => Node::Apply(op, args),
    }
}

/// `(c, T)` with the node equal to `c * T`.
fn coefficient(n: &Node) -> (f64, Node) {
    match n {
        Node::Apply(Op::Mul, a) => match (&a[0], &a[1]) {
            (Node::Const(c), t) | (t, Node::Const(c)) => {
                let (d, inner) = coefficient(t);
                (c * d, inner)
            }
            _ => (1.0, n.clone()),
        },
        Node::Apply(Op::Neg, a) => {
            let (d, inner) = coefficient(&a[0]);
            (-d, inner)
        }
        _ => (1.0, n.clone()),
    }
}

fn scaled(c: f64, t: Node) -> Node {
    if c == 1.0 { t } else { Node::Apply(Op::Mul, vec![Node::Const(c), t]) }
}

/// The signed addends of a maximal sum.
fn addends(n: &Node, sign: f64, out: &mut Vec<(f64, Node)>, offset: &mut f64) {
    match n {
        Node::Apply(op @ (Op::Add | Op::Sub), a) => {
            addends(&a[0], sign, out, offset);
            addends(&a[1], if *op == Op::Sub { -sign } else { sign }, out, offset);
        }
        Node::Const(c) => *offset += sign * c,
        other => {
            let (c, t) = coefficient(other);
            match out.iter_mut().find(|(_, u)| *u == t) {
                Some((d, _)) => *d += sign * c,
                None => out.push((sign * c, t)),
            }
        }
    }
}

fn collect_sum(n: Node) -> Node {
    let mut terms = Vec::new();
    let mut offset = 0.0;
    addends(&n, 1.0, &mut terms, &mut offset);
    terms.retain(|(c, _)| *c != 0.0);
    // A positive term first reads best (`s1 - 2*s3`, not `-2*s3 + s1`).
    if let Some(first) = terms.iter().position(|(c, _)| *c > 0.0) {
        let t = terms.remove(first);
        terms.insert(0, t);
    }
    // With no positive term, a positive offset leads instead (`1.6 - exp(s1)`).
    let mut acc: Option<Node> = None;
    if offset > 0.0 && terms.first().is_none_or(|(c, _)| *c < 0.0) {
        acc = Some(Node::Const(offset));
        offset = 0.0;
    }
    for (c, t) in terms {
        acc = Some(match acc {
            None => scaled(c, t),
            Some(a) if c > 0.0 => Node::Apply(Op::Add, vec![a, scaled(c, t)]),
            Some(a) => Node::Apply(Op::Sub, vec![a, scaled(-c, t)]),
        });
    }
    match acc {
        None => Node::Const(offset),
        Some(a) if offset > 0.0 => Node::Apply(Op::Add, vec![a, Node::Const(offset)]),
        Some(a) if offset < 0.0 => Node::Apply(Op::Sub, vec![a, Node::Const(-offset)]),
        Some(a) => a,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(text: &str) -> String {
        dsp_codegen::infix::print(&simplify(&dsp_codegen::infix::parse(text, 4).unwrap()))
    }

    #[test]
    fn like_terms_are_collected_and_constants_folded() {
        assert_eq!(s("(s2 - s2 - s2 - s2 - s3 - s3)/s1 - s2 - s2"), "(-2*s2 - 2*s3)/s1 - 2*s2");
        assert_eq!(s("s3*(log(0.1 + 5) - exp(exp(s1))) + s3"), "s3*(1.62924053973028 - exp(exp(s1))) + s3");
        assert_eq!(s("5*(2*s1) + 1 - 1"), "10*s1");
        assert_eq!(s("s1 - s1"), "0");
        assert_eq!(s("1*s4 + 0.5 + 0.25"), "s4 + 0.75");
        assert_eq!(s("sin(s1)"), "sin(s1)");
        // log(-1) is not finite: it stays an expression.
        assert_eq!(s("log(0 - 1) + s1"), "log(-1) + s1");
    }
}
