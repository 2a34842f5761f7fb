//! `dsp-codegen --report`: what a policy costs on a target.

use dsp_runtime::{Op, Policy};

use crate::emit::{FloatType, straight_line};
use crate::policy::PolicyFile;

/// The figures of one action's expression.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionReport {
    /// The expression in infix notation.
    pub formula: String,
    /// Its length in prefix tokens.
    pub tokens: usize,
    /// `(op, count)` for every op used, in op-table order.
    pub ops: Vec<(Op, usize)>,
    /// The evaluation stack depth of this expression alone.
    pub stack_depth: usize,
}

/// The figures of a whole policy in one precision.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// The environment the policy names, if any.
    pub env: Option<String>,
    /// The precision reported on.
    pub float: FloatType,
    /// Inputs `s1..sn`.
    pub observation_size: usize,
    /// One report per action dimension.
    pub actions: Vec<ActionReport>,
    /// The deepest stack of any action: scratch values an interpreter evaluation needs.
    pub stack_depth: usize,
    /// Bytes of RAM one bytecode evaluation needs (the scratch stack).
    pub ram_bytes: usize,
    /// Temporaries alive at once in the generated C / Rust, in bytes.
    pub generated_ram_bytes: usize,
    /// Length of the bytecode in this precision.
    pub bytecode_bytes: usize,
    /// The bytecode's CRC-32.
    pub checksum: u32,
    /// The dsp-math functions exact C calls (`dsp_sinf`, ...), and the flash they take on
    /// thumbv7em-none-eabihf, measured (see [`exact_math_flash`]).
    pub math_functions: Vec<&'static str>,
    /// Their flash together, in bytes.
    pub math_flash_bytes: u32,
}

/// Bytes of flash (text + data) that dsp-math's functions for `ops` take on
/// thumbv7em-none-eabihf (Cortex-M4F), linked alone: a measured table over every subset of the
/// seven functions, since they share code (sin and cos their argument reduction; in f64 all of
/// them the software double-precision routines, the M4F's FPU being single-precision).
///
/// Measured by `dsp-math/scripts/flash-table.sh` (rustc 1.95.0, release profile,
/// arm-none-eabi-gcc 12.2.1, -Os caller). A firmware that already links some of the same code
/// (soft-double routines for printf, say) pays less: docs/semantics.md ("Cost") has what the
/// LunarLander policy adds to examples/firmware-c over `--math platform` (newlib).
pub fn exact_math_flash(ops: &[Op], float: FloatType) -> u32 {
    let mask: usize = ops
        .iter()
        .map(|op| match op {
            Op::Sin => 1,
            Op::Cos => 2,
            Op::Exp => 4,
            Op::Log => 8,
            Op::Abs => 16,
            Op::Sqrt => 32,
            Op::Tanh => 64,
            Op::Add | Op::Sub | Op::Mul | Op::Div | Op::Neg | Op::Square => 0,
        })
        .fold(0, |m, bit| m | bit);
    match float {
        FloatType::F32 => FLASH_F32[mask],
        FloatType::F64 => FLASH_F64[mask],
    }
}

/// `exact_math_flash` by subset, bit i set for the i-th of sin cos exp log abs sqrt tanh.
const FLASH_F32: [u32; 128] = [
    0, 10926, 10798, 12542, 514, 11422, 11294, 13038, 314, 11222, 11094, 12838, 810, 11718, 11590, 13334, 40, 10950,
    10822, 12566, 538, 11446, 11318, 13062, 338, 11246, 11118, 12862, 834, 11742, 11614, 13358, 518, 11430, 11302,
    13046, 1014, 11926, 11798, 13542, 814, 11726, 11598, 13342, 1310, 12222, 12094, 13838, 542, 11454, 11326, 13070,
    1038, 11950, 11822, 13566, 838, 11750, 11622, 13366, 1334, 12246, 12118, 13862, 802, 11710, 11582, 13326, 1298,
    12206, 12078, 13822, 1098, 12006, 11878, 13622, 1594, 12502, 12374, 14118, 826, 11734, 11606, 13350, 1322, 12230,
    12102, 13846, 1122, 12030, 11902, 13646, 1618, 12526, 12398, 14142, 1302, 12214, 12086, 13830, 1798, 12710, 12582,
    14326, 1598, 12510, 12382, 14126, 2094, 13006, 12878, 14622, 1326, 12238, 12110, 13854, 1822, 12734, 12606, 14350,
    1622, 12534, 12406, 14150, 2118, 13030, 12902, 14646,
];
const FLASH_F64: [u32; 128] = [
    0, 11774, 12166, 13198, 4654, 14214, 14606, 15638, 3630, 13470, 13854, 14894, 5478, 14966, 15350, 16390, 70, 11830,
    12214, 13254, 4702, 14270, 14654, 15694, 3686, 13518, 13910, 14942, 5534, 15014, 15406, 16438, 2526, 12494, 12886,
    13918, 5454, 14934, 15326, 16358, 4358, 14182, 14582, 15606, 6206, 15678, 16078, 17102, 2582, 12542, 12942, 13966,
    5510, 14982, 15382, 16406, 4406, 14238, 14630, 15662, 6254, 15734, 16126, 17158, 5406, 14966, 15358, 16390, 6486,
    16046, 16438, 17470, 6238, 15710, 16110, 17134, 7318, 16790, 17190, 18214, 5462, 15014, 15414, 16438, 6542, 16094,
    16494, 17518, 6286, 15766, 16158, 17190, 7366, 16846, 17238, 18270, 6206, 15686, 16078, 17110, 7286, 16766, 17158,
    18190, 6950, 16438, 16822, 17862, 8030, 17518, 17902, 18942, 6254, 15742, 16126, 17166, 7334, 16822, 17206, 18246,
    7006, 16486, 16878, 17910, 8086, 17566, 17958, 18990,
];

/// Why a report could not be made.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReportError(pub String);

impl std::fmt::Display for ReportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ReportError {}

/// The figures of `policy` in precision `float` (what `dsp-codegen --report` prints).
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
    let mut used: Vec<Op> = policy.actions.iter().flat_map(|e| e.ops()).collect();
    used.sort();
    used.dedup();
    let math_functions = used
        .iter()
        .filter_map(|&op| dsp_math::export(op))
        .map(|e| match float {
            FloatType::F32 => e.f32_symbol,
            FloatType::F64 => e.f64_symbol,
        })
        .collect();
    let math_flash_bytes = exact_math_flash(&used, float);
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
        math_functions,
        math_flash_bytes,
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
        writeln!(f, "  checksum              {:#010x} (CRC-32)", self.checksum)?;
        if self.math_functions.is_empty() {
            write!(f, "  exact C math          none: the C calls no library function")
        } else {
            write!(
                f,
                "  exact C math          {} bytes of flash on thumbv7em-none-eabihf at most ({}, dsp-math)",
                self.math_flash_bytes,
                self.math_functions.join(" ")
            )
        }
    }
}
