//! policy.json: the exchange file between the trainer, codegen and users (`docs/policy-json.md`).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use dsp_runtime::{Op, PolicyParts, Precision};

use crate::expr::{ConstPool, Expr, Term, number_text, parse_term};
use crate::{envs, infix};

/// The `format` this crate writes.
pub const FORMAT: &str = "dsp-policy/1";

/// A validated policy: what a policy.json says, with everything derivable derived.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyFile {
    /// The environment id, if the policy belongs to one.
    pub env: Option<String>,
    /// Observation size: the inputs are `s1..s{observation_size}`.
    pub observation_size: usize,
    /// `(low, high)` per action dimension.
    pub action_bounds: Vec<(f64, f64)>,
    /// The token library the expressions were searched in: op names and constants.
    pub library: Vec<String>,
    /// One expression per action dimension.
    pub actions: Vec<Expr>,
    /// Where the policy came from (written by the trainer).
    pub provenance: Option<Provenance>,
}

/// How a policy was found and how well it did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The version of the producer.
    pub dsp_version: String,
    /// The search's seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Mean return over the training episodes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_reward: Option<f64>,
    /// Held-out evaluation of this policy.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heldout: Option<Evaluation>,
    /// Held-out evaluation before constant optimization, when it ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heldout_before_constant_optimization: Option<Evaluation>,
    /// The resolved training configuration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<Value>,
    /// Anything else the producer recorded (anchoring rounds, wall time, timestamps).
    #[serde(flatten)]
    pub extra: BTreeMap<String, Value>,
}

/// Statistics of the returns over held-out episodes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    /// Number of episodes, on seeds `first_seed..first_seed + episodes`.
    pub episodes: usize,
    /// The first episode's seed.
    pub first_seed: u64,
    /// `f64` or `f32`: the precision the policy was evaluated in.
    pub precision: String,
    /// Mean return.
    pub mean: f64,
    /// Standard deviation of the returns.
    pub std: f64,
    /// Lowest return.
    pub min: f64,
    /// Highest return.
    pub max: f64,
}

/// A problem with a policy.json, naming the JSON path it is at.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PolicyError {
    /// `actions[1].infix`, or `.` for the whole document.
    pub path: String,
    /// What is wrong there.
    pub message: String,
}

impl std::fmt::Display for PolicyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path, self.message)
    }
}

impl std::error::Error for PolicyError {}

fn at(path: impl Into<String>, message: impl Into<String>) -> PolicyError {
    PolicyError { path: path.into(), message: message.into() }
}

// The document as it is on disk. Everything but `actions` may be left out by a person writing
// one by hand; `PolicyFile::from_json` derives or checks the rest.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Document {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    format: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    env: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    observation_size: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    action_size: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    action_bounds: Option<Vec<[f64; 2]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    library: Option<Vec<String>>,
    actions: Vec<ActionDocument>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    provenance: Option<Provenance>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ActionDocument {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    prefix: Option<Vec<PrefixToken>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    infix: Option<String>,
}

/// A prefix token: a string (`"mul"`, `"s3"`, `"10"`) or, for convenience, a JSON number.
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum PrefixToken {
    Text(String),
    Number(f64),
}

impl PolicyFile {
    /// A policy from its parts, checked like a document; the library is derived from the ops
    /// and constants the actions use.
    pub fn new(
        env: Option<String>,
        observation_size: usize,
        action_bounds: Vec<(f64, f64)>,
        actions: Vec<Expr>,
    ) -> Result<PolicyFile, PolicyError> {
        check_shape(observation_size, &action_bounds, actions.len())?;
        for (i, e) in actions.iter().enumerate() {
            if e.n_inputs() != observation_size {
                return Err(at(
                    format!("actions[{i}]"),
                    format!("written over {} inputs, the observation has {observation_size}", e.n_inputs()),
                ));
            }
        }
        let library = derived_library(&actions);
        Ok(PolicyFile { env, observation_size, action_bounds, library, actions, provenance: None })
    }

    /// Reads and validates a policy.json document.
    pub fn from_json(text: &str) -> Result<PolicyFile, PolicyError> {
        check_objects(text)?;
        let mut de = serde_json::Deserializer::from_str(text);
        let doc: Document = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            at(if path.is_empty() || path == "?" { ".".to_string() } else { path }, inner.to_string())
        })?;
        de.end().map_err(|e| at(".", e.to_string()))?;
        Self::from_document(doc)
    }

    fn from_document(doc: Document) -> Result<PolicyFile, PolicyError> {
        if let Some(format) = &doc.format {
            if format != FORMAT {
                return Err(at("format", format!("unsupported format {format:?}; this dsp reads {FORMAT:?}")));
            }
        }
        let known = match &doc.env {
            Some(id) => envs::lookup(id),
            None => None,
        };
        let observation_size = match (doc.observation_size, known) {
            (Some(n), Some(k)) if n != k.observation_size => {
                return Err(at("observation_size", format!("{n}, but {} has {}", k.id, k.observation_size)));
            }
            (Some(n), _) => n,
            (None, Some(k)) => k.observation_size,
            (None, None) => {
                return Err(at(
                    "observation_size",
                    match &doc.env {
                        Some(id) => format!("missing, and {id:?} is not a built-in environment"),
                        None => "missing: give `env` (a built-in environment) or `observation_size`".into(),
                    },
                ));
            }
        };
        let action_bounds: Vec<(f64, f64)> = match (&doc.action_bounds, known) {
            (Some(b), Some(k)) => {
                // A named environment fixes the interface: the bounds given must be its own.
                if b.len() != k.action_bounds.len() {
                    return Err(at(
                        "action_bounds",
                        format!("{} bounds, but {} has {} action(s)", b.len(), k.id, k.action_bounds.len()),
                    ));
                }
                for (i, (&[lo, hi], &(klo, khi))) in b.iter().zip(k.action_bounds).enumerate() {
                    if lo.to_bits() != klo.to_bits() || hi.to_bits() != khi.to_bits() {
                        return Err(at(
                            format!("action_bounds[{i}]"),
                            format!("[{lo}, {hi}], but {}'s action {} is bounded by [{klo}, {khi}]", k.id, i + 1),
                        ));
                    }
                }
                b.iter().map(|&[lo, hi]| (lo, hi)).collect()
            }
            (Some(b), None) => b.iter().map(|&[lo, hi]| (lo, hi)).collect(),
            (None, Some(k)) => k.action_bounds.to_vec(),
            (None, None) => {
                return Err(at("action_bounds", "missing: give `env` (a built-in environment) or `action_bounds`"));
            }
        };
        if let Some(n) = doc.action_size {
            if n != action_bounds.len() {
                return Err(at("action_size", format!("{n}, but there are {} action bounds", action_bounds.len())));
            }
        }
        check_shape(observation_size, &action_bounds, doc.actions.len())?;
        let actions = doc
            .actions
            .iter()
            .enumerate()
            .map(|(i, a)| parse_action(a, i, observation_size))
            .collect::<Result<Vec<Expr>, PolicyError>>()?;
        let library = match doc.library {
            Some(library) => {
                check_library(&library, &actions)?;
                library
            }
            None => derived_library(&actions),
        };
        Ok(PolicyFile { env: doc.env, observation_size, action_bounds, library, actions, provenance: doc.provenance })
    }

    /// The complete document, deterministic: fixed key order, shortest round-trip numbers.
    pub fn to_json(&self) -> String {
        let doc = Document {
            format: Some(FORMAT.to_string()),
            env: self.env.clone(),
            observation_size: Some(self.observation_size),
            action_size: Some(self.action_bounds.len()),
            action_bounds: Some(self.action_bounds.iter().map(|&(lo, hi)| [lo, hi]).collect()),
            library: Some(self.library.clone()),
            actions: self
                .actions
                .iter()
                .map(|e| ActionDocument {
                    prefix: Some(e.prefix_strings().into_iter().map(PrefixToken::Text).collect()),
                    infix: Some(infix::print(e)),
                })
                .collect(),
            provenance: self.provenance.clone(),
        };
        let value = serde_json::to_value(&doc).unwrap_or(Value::Null);
        let mut text = String::new();
        write_pretty(&value, 0, &mut text);
        text.push('\n');
        text
    }

    /// The readable infix formula of every action, `a1 = ...` one per line.
    pub fn formulas(&self) -> Vec<String> {
        self.actions.iter().map(infix::print).collect()
    }

    /// The runtime's view: tokens with a shared constant pool, for encoding.
    pub fn runtime_parts(&self) -> RuntimeParts {
        let mut pool = ConstPool::default();
        let programs = self.actions.iter().map(|e| e.to_tokens(&mut pool)).collect();
        RuntimeParts {
            programs,
            consts: pool.values().to_vec(),
            bounds: self.action_bounds.clone(),
            n_inputs: self.observation_size,
        }
    }

    /// The policy as dsp-runtime bytecode in precision `T`.
    pub fn to_bytecode<T: Precision>(&self) -> Result<Vec<u8>, dsp_runtime::EncodeError> {
        self.runtime_parts().encode::<T>()
    }
}

/// Programs, pool and bounds in the runtime's terms (values still `f64`).
#[derive(Clone, Debug, PartialEq)]
pub struct RuntimeParts {
    /// Observation size.
    pub n_inputs: usize,
    /// `(low, high)` of each action.
    pub bounds: Vec<(f64, f64)>,
    /// The constant pool the programs' `Token::Const` index.
    pub consts: Vec<f64>,
    /// One prefix token list per action.
    pub programs: Vec<Vec<dsp_runtime::Token>>,
}

impl RuntimeParts {
    /// Encodes in precision `T` (constants and bounds rounded to nearest, docs/semantics.md).
    pub fn encode<T: Precision>(&self) -> Result<Vec<u8>, dsp_runtime::EncodeError> {
        let bounds: Vec<(T, T)> = self.bounds.iter().map(|&(lo, hi)| (T::from_f64(lo), T::from_f64(hi))).collect();
        let consts: Vec<T> = self.consts.iter().map(|&c| T::from_f64(c)).collect();
        let programs: Vec<&[dsp_runtime::Token]> = self.programs.iter().map(Vec::as_slice).collect();
        let parts = PolicyParts { n_inputs: self.n_inputs, bounds: &bounds, consts: &consts, programs: &programs };
        let mut bytes = vec![0; parts.encoded_len()?];
        parts.encode(&mut bytes)?;
        Ok(bytes)
    }
}

/// serde reads a struct from a JSON array of its fields in order, so `[null, "Pendulum-v0", ...]`
/// would be a policy. A policy, its actions and its provenance are JSON objects; anything else
/// is refused here, before the typed parse (which reports syntax errors with their position).
fn check_objects(text: &str) -> Result<(), PolicyError> {
    let Ok(value) = serde_json::from_str::<Value>(text) else {
        return Ok(());
    };
    let kind = |v: &Value| match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    };
    let Value::Object(map) = &value else {
        return Err(at(".", format!("a policy is a JSON object ({{\"actions\": ...}}), not {}", kind(&value))));
    };
    if let Some(Value::Array(actions)) = map.get("actions") {
        for (i, action) in actions.iter().enumerate() {
            if !action.is_object() {
                return Err(at(
                    format!("actions[{i}]"),
                    format!(
                        "an action is a JSON object ({{\"prefix\": ...}} or {{\"infix\": ...}}), not {}",
                        kind(action)
                    ),
                ));
            }
        }
    }
    if let Some(provenance) = map.get("provenance") {
        if !provenance.is_object() {
            return Err(at("provenance", format!("a JSON object, not {}", kind(provenance))));
        }
        for key in ["heldout", "heldout_before_constant_optimization"] {
            if let Some(v) = provenance.get(key).filter(|v| !v.is_object() && !v.is_null()) {
                return Err(at(format!("provenance.{key}"), format!("a JSON object, not {}", kind(v))));
            }
        }
    }
    Ok(())
}

fn check_shape(observation_size: usize, action_bounds: &[(f64, f64)], actions: usize) -> Result<(), PolicyError> {
    if observation_size == 0 || observation_size > 255 {
        return Err(at("observation_size", format!("{observation_size}: must be 1 to 255")));
    }
    for (i, &(lo, hi)) in action_bounds.iter().enumerate() {
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(at(
                format!("action_bounds[{i}]"),
                format!("[{lo}, {hi}]: bounds must be finite with low <= high"),
            ));
        }
    }
    if actions != action_bounds.len() {
        return Err(at("actions", format!("{actions} expressions for {} action dimensions", action_bounds.len())));
    }
    if action_bounds.is_empty() || action_bounds.len() > 255 {
        return Err(at("actions", format!("{} action dimensions: a policy has 1 to 255", action_bounds.len())));
    }
    Ok(())
}

fn parse_action(action: &ActionDocument, i: usize, n_inputs: usize) -> Result<Expr, PolicyError> {
    let from_prefix = match &action.prefix {
        Some(tokens) => Some(parse_prefix(tokens, i, n_inputs)?),
        None => None,
    };
    let from_infix = match &action.infix {
        Some(text) => Some(infix::parse(text, n_inputs).map_err(|e| at(format!("actions[{i}].infix"), e.to_string()))?),
        None => None,
    };
    match (from_prefix, from_infix) {
        (Some(p), Some(f)) if p != f => {
            // Name the first token that differs: a constant's sign of zero does not show in
            // the printed formulas.
            let k = p
                .terms()
                .iter()
                .zip(f.terms())
                .position(|(a, b)| a != b)
                .unwrap_or(p.terms().len().min(f.terms().len()));
            let token = |e: &Expr| e.prefix_strings().get(k).cloned().unwrap_or_else(|| "the end".to_string());
            Err(at(
                format!("actions[{i}]"),
                format!(
                    "prefix and infix differ at prefix token {k} ({:?} against {:?} in the infix): prefix reads {:?}, infix reads {:?}",
                    token(&p),
                    token(&f),
                    infix::print(&p),
                    infix::print(&f)
                ),
            ))
        }
        (Some(p), _) => Ok(p),
        (None, Some(f)) => Ok(f),
        (None, None) => Err(at(format!("actions[{i}]"), "needs `prefix` or `infix`")),
    }
}

fn parse_prefix(tokens: &[PrefixToken], i: usize, n_inputs: usize) -> Result<Expr, PolicyError> {
    let mut terms = Vec::with_capacity(tokens.len());
    for (k, token) in tokens.iter().enumerate() {
        let path = || format!("actions[{i}].prefix[{k}]");
        let term = match token {
            PrefixToken::Number(x) => Term::Const(*x),
            PrefixToken::Text(text) => parse_term(text).ok_or_else(|| {
                at(
                    path(),
                    format!(
                        "{text:?} is not a token (an op name like \"mul\", an input like \"s1\", or a finite number)"
                    ),
                )
            })?,
        };
        if let Term::Input(s) = term {
            if usize::from(s) >= n_inputs {
                return Err(at(path(), format!("s{}: the observation has {n_inputs} values", u16::from(s) + 1)));
            }
        }
        terms.push(term);
    }
    Expr::new(terms, n_inputs).map_err(|e| at(format!("actions[{i}].prefix"), e.to_string()))
}

fn derived_library(actions: &[Expr]) -> Vec<String> {
    let mut ops: Vec<Op> = actions.iter().flat_map(Expr::ops).collect();
    ops.sort();
    ops.dedup();
    let mut names: Vec<String> = ops.iter().map(|op| op.name().to_string()).collect();
    let mut consts: Vec<f64> = actions
        .iter()
        .flat_map(|e| e.terms().iter().filter_map(|t| if let Term::Const(c) = t { Some(*c) } else { None }))
        .collect();
    consts.sort_by(f64::total_cmp);
    consts.dedup_by(|a, b| a.to_bits() == b.to_bits());
    names.extend(consts.into_iter().map(number_text));
    names
}

fn check_library(library: &[String], actions: &[Expr]) -> Result<(), PolicyError> {
    for (k, name) in library.iter().enumerate() {
        let term = parse_term(name).filter(|t| !matches!(t, Term::Input(_)));
        if term.is_none() && name != "const" {
            return Err(at(format!("library[{k}]"), format!("{name:?} is not an op name or a number")));
        }
    }
    for (i, expr) in actions.iter().enumerate() {
        for op in expr.ops() {
            if !library.iter().any(|name| name == op.name()) {
                return Err(at(format!("actions[{i}]"), format!("uses {op}, which is not in the library")));
            }
        }
    }
    Ok(())
}

/// Pretty JSON with arrays of scalars on one line (`"prefix": ["add", "mul", ...]`), so that a
/// policy reads as a page rather than a column.
fn write_pretty(value: &Value, indent: usize, out: &mut String) {
    let pad = |n: usize| "  ".repeat(n);
    let scalar = |v: &Value| !matches!(v, Value::Array(_) | Value::Object(_));
    let flat = |v: &Value| match v {
        Value::Array(items) => {
            items.iter().all(|i| scalar(i) || matches!(i, Value::Array(inner) if inner.iter().all(scalar)))
        }
        _ => true,
    };
    match value {
        Value::Object(map) if !map.is_empty() => {
            out.push_str("{\n");
            for (k, (key, v)) in map.iter().enumerate() {
                out.push_str(&pad(indent + 1));
                out.push_str(&serde_json::to_string(key).unwrap_or_default());
                out.push_str(": ");
                write_pretty(v, indent + 1, out);
                out.push_str(if k + 1 < map.len() { ",\n" } else { "\n" });
            }
            out.push_str(&pad(indent));
            out.push('}');
        }
        Value::Array(items) if !items.is_empty() && !flat(value) => {
            out.push_str("[\n");
            for (k, v) in items.iter().enumerate() {
                out.push_str(&pad(indent + 1));
                write_pretty(v, indent + 1, out);
                out.push_str(if k + 1 < items.len() { ",\n" } else { "\n" });
            }
            out.push_str(&pad(indent));
            out.push(']');
        }
        Value::Array(items) => {
            out.push('[');
            for (k, v) in items.iter().enumerate() {
                if k > 0 {
                    out.push_str(", ");
                }
                write_pretty(v, indent, out);
            }
            out.push(']');
        }
        other => out.push_str(&serde_json::to_string(other).unwrap_or_default()),
    }
}
