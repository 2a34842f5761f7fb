//! `dsp-codegen --report`: what a policy costs on a target.

use dsp_runtime::{Op, Policy};

use crate::emit::{FloatType, straight_line};
use crate::policy::PolicyFile;

/// The figures of one action's expression.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionReport {
    pub formula: String,
    pub tokens: usize,
    /// `(op, count)` for every op used, in op-table order.
    pub ops: Vec<(Op, usize)>,
    pub stack_depth: usize,
}

/// The figures of a whole policy in one precision.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub env: Option<String>,
    pub float: FloatType,
    pub observation_size: usize,
    pub actions: Vec<ActionReport>,
    /// The deepest stack of any action: scratch values an interpreter evaluation needs.
    pub stack_depth: usize,
    /// Bytes of RAM one bytecode evaluation needs (the scratch stack).
    pub ram_bytes: usize,
    /// Temporaries alive at once in the generated C / Rust, in bytes.
    pub generated_ram_bytes: usize,
    pub bytecode_bytes: usize,
    pub checksum: u32,
}

/// Why a report could not be made.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReportError(pub String);

impl std::fmt::Display for ReportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ReportError {}

pub fn report(policy: &PolicyFile, float: FloatType) -> Result<Report, ReportError> {
    crate::emit::check_representable(policy, float).map_err(|e| ReportError(e.to_string()))?;
    let (bytecode_bytes, checksum, stack_depth, ram_bytes) = match float {
        FloatType::F32 => figures::<f32>(policy)?,
        FloatType::F64 => figures::<f64>(policy)?,
    };
    let formulas = policy.formulas();
    let actions = policy
        .actions
        .iter()
        .zip(formulas)
        .map(|(e, formula)| ActionReport {
            formula,
            tokens: e.terms().len(),
            ops: e
                .ops()
                .into_iter()
                .map(|op| (op, e.terms().iter().filter(|t| **t == crate::expr::Term::Op(op)).count()))
                .collect(),
            stack_depth: e.stack_depth(),
        })
        .collect();
    let generated_ram_bytes =
        policy.actions.iter().map(|e| straight_line(e, float).max_live).max().unwrap_or(0) * float.bytes();
    Ok(Report {
        env: policy.env.clone(),
        float,
        observation_size: policy.observation_size,
        actions,
        stack_depth,
        ram_bytes,
        generated_ram_bytes,
        bytecode_bytes,
        checksum,
    })
}

fn figures<T: dsp_runtime::Precision>(policy: &PolicyFile) -> Result<(usize, u32, usize, usize), ReportError> {
    let bytes = policy.to_bytecode::<T>().map_err(|e| ReportError(e.to_string()))?;
    let decoded = Policy::<T>::decode(&bytes).map_err(|e| ReportError(format!("internal: {e}")))?;
    Ok((bytes.len(), decoded.checksum(), decoded.stack_depth(), decoded.eval_ram_bytes()))
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "policy{}: {} inputs, {} action(s), {}",
            self.env.as_ref().map(|e| format!(" for {e}")).unwrap_or_default(),
            self.observation_size,
            self.actions.len(),
            self.float.name()
        )?;
        for (i, a) in self.actions.iter().enumerate() {
            let ops: Vec<String> = a.ops.iter().map(|(op, n)| format!("{op} {n}")).collect();
            let total: usize = a.ops.iter().map(|(_, n)| n).sum();
            writeln!(f, "  a{} = {}", i + 1, a.formula)?;
            writeln!(
                f,
                "       {} ops ({}), {} tokens, stack depth {}",
                total,
                ops.join(", "),
                a.tokens,
                a.stack_depth
            )?;
        }
        writeln!(f, "  max stack depth       {}", self.stack_depth)?;
        writeln!(f, "  RAM per evaluation    {} bytes (bytecode interpreter scratch)", self.ram_bytes)?;
        writeln!(f, "  RAM, generated code   {} bytes of temporaries at most", self.generated_ram_bytes)?;
        writeln!(f, "  bytecode size         {} bytes", self.bytecode_bytes)?;
        write!(f, "  checksum              {:#010x} (CRC-32)", self.checksum)
    }
}
