//! C99: a `.h` + `.c` pair (or one header), no allocation, no recursion, straight-line code.

use dsp_runtime::Op;

use super::{EmitError, FloatType, Name, Operand, StraightLine, check_representable, straight_line};
use crate::policy::PolicyFile;

/// Where the C gets the ops that are library functions (`sin cos exp log abs sqrt tanh`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Math {
    /// dsp-math's `dsp_sinf`, ...: the runtime's own functions in a static library, so the C
    /// computes every action bit for bit as the runtime does (link `libdsp_math.a`).
    #[default]
    Exact,
    /// The platform's `<math.h>` (`sinf`, ...; link `-lm`): no library to build, but results
    /// differ from the runtime's with no useful bound (docs/semantics.md, "Backends").
    Platform,
}

impl Math {
    pub fn name(self) -> &'static str {
        match self {
            Math::Exact => "exact",
            Math::Platform => "platform",
        }
    }
}

/// What to generate.
#[derive(Clone, Debug, Default)]
pub struct COptions {
    /// Prefix of every generated identifier: `<name>_act`, `<NAME>_OBS_SIZE`.
    pub name: Name,
    pub float: FloatType,
    /// Everything in the header, the function `static inline`.
    pub single_header: bool,
    pub math: Math,
    /// The file name the `.c` includes its header by; `<name>.h` when `None`.
    pub header_name: Option<String>,
}

/// Generated C. `source` is `None` with [`COptions::single_header`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CFiles {
    /// The header's file name: [`COptions::header_name`], or `<name>.h`.
    pub header_name: String,
    pub header: String,
    pub source_name: String,
    pub source: Option<String>,
}

struct Spell {
    ty: &'static str,
    suffix: &'static str,
    bits: &'static str,
    key: &'static str,
    exponent_mask: &'static str,
    sign_mask: &'static str,
}

fn spell(float: FloatType) -> Spell {
    match float {
        FloatType::F32 => Spell {
            ty: "float",
            suffix: "f",
            bits: "uint32_t",
            key: "int32_t",
            exponent_mask: "UINT32_C(0x7f800000)",
            sign_mask: "UINT32_C(0x80000000)",
        },
        FloatType::F64 => Spell {
            ty: "double",
            suffix: "",
            bits: "uint64_t",
            key: "int64_t",
            exponent_mask: "UINT64_C(0x7ff0000000000000)",
            sign_mask: "UINT64_C(0x8000000000000000)",
        },
    }
}

/// The C function computing `op`, or `None` for an op C writes with its own operators.
fn function(op: Op, float: FloatType, math: Math) -> Option<&'static str> {
    let export = dsp_math::export(op)?;
    let f32 = float == FloatType::F32;
    Some(match math {
        Math::Exact => {
            if f32 {
                export.f32_symbol
            } else {
                export.f64_symbol
            }
        }
        // The platform's function of the same name without the prefix: `dsp_sinf` is `sinf`.
        Math::Platform => {
            let symbol = if f32 { export.f32_symbol } else { export.f64_symbol };
            symbol.trim_start_matches("dsp_")
        }
    })
}

fn bits_literal(value: f64, float: FloatType) -> String {
    match float {
        FloatType::F32 => format!("UINT32_C(0x{:08x})", (value as f32).to_bits()),
        FloatType::F64 => format!("UINT64_C(0x{:016x})", value.to_bits()),
    }
}

/// A constant: a decimal literal that reads back as exactly `value` in `float`, or, for a
/// folded NaN or infinity, its bits.
fn literal(value: f64, float: FloatType, name: &str) -> String {
    if !value.is_finite() {
        return format!("{name}_from_bits({})", bits_literal(value, float));
    }
    let digits = float.literal_digits(value);
    let text = format!("{digits}{}", spell(float).suffix);
    if value.is_sign_negative() { format!("({text})") } else { text }
}

fn operand(o: Operand, float: FloatType, name: &str) -> String {
    match o {
        Operand::Input(i) => format!("obs[{i}]"),
        Operand::Const(c) => literal(c, float, name),
        Operand::Temp(k) => format!("t{k}"),
    }
}

fn step_expression(op: Op, args: &[String], float: FloatType, math: Math, name: &str) -> String {
    match op {
        Op::Add => format!("{} + {}", args[0], args[1]),
        Op::Sub => format!("{} - {}", args[0], args[1]),
        Op::Mul => format!("{} * {}", args[0], args[1]),
        Op::Div => format!("{} / {}", args[0], args[1]),
        // The sign bit flipped in integer arithmetic: what `neg` is, and what no floating-point
        // flag can rewrite (clang 14 under -freciprocal-math folds -(x/-c) into x*(1/c) even
        // inside float_control(precise, on)).
        Op::Neg => format!("{name}_neg({})", args[0]),
        Op::Square => format!("{} * {}", args[0], args[0]),
        Op::Sin | Op::Cos | Op::Exp | Op::Log | Op::Sqrt | Op::Tanh | Op::Abs => {
            format!("{}({})", function(op, float, math).unwrap_or_default(), args[0])
        }
    }
}

/// The preprocessor checks: flags under which C would not compute IEEE operations one at a
/// time, rounded to the generated type.
fn checks(name: &str, upper: &str, float: FloatType) -> String {
    // What gcc 12 and clang 14 predefine under -ffast-math and its parts (`cc -dM -E`).
    // __NO_MATH_ERRNO__ and __NO_TRAPPING_MATH__ change nothing the policy computes. clang 14
    // defines nothing for -fassociative-math, -freciprocal-math or -fno-signed-zeros alone;
    // the pragmas in the function body turn those off for clang (docs/semantics.md).
    // FLT_EVAL_METHOD 16, 32 and 64 (ISO/IEC TS 18661-3; gcc gives 16 with AVX512-FP16) widen
    // only types narrower than _Float16, _Float32 and _Float64 respectively.
    let eval = match float {
        // float evaluated in double and rounded to float on assignment gives the correctly
        // rounded float result of + - * / (double has more than 2*24+2 bits): 1 and 64 are exact.
        FloatType::F32 => {
            "FLT_EVAL_METHOD != 0 && FLT_EVAL_METHOD != 1 && FLT_EVAL_METHOD != 16 && FLT_EVAL_METHOD != 32 && \\\n    FLT_EVAL_METHOD != 64"
        }
        FloatType::F64 => {
            "FLT_EVAL_METHOD != 0 && FLT_EVAL_METHOD != 16 && FLT_EVAL_METHOD != 32 && FLT_EVAL_METHOD != 64"
        }
    };
    format!(
        "#if defined(__FAST_MATH__) || (defined(__FINITE_MATH_ONLY__) && __FINITE_MATH_ONLY__) || \\\n    \
         defined(__ASSOCIATIVE_MATH__) || defined(__RECIPROCAL_MATH__) || defined(__NO_SIGNED_ZEROS__)\n\
         #ifndef {upper}_ALLOW_FAST_MATH\n\
         #error \"{name}: -ffast-math (or one of its parts) changes what the policy computes; compile without it, or define {upper}_ALLOW_FAST_MATH for actions that are finite and within bounds but not the scored ones\"\n\
         #endif\n\
         #endif\n\
         #if !defined(FLT_EVAL_METHOD) || ({eval})\n\
         #ifndef {upper}_ALLOW_FAST_MATH\n\
         #error \"{name}: FLT_EVAL_METHOD: this compiler evaluates with excess precision (x87?); use SSE2 (-msse2 -mfpmath=sse) or define {upper}_ALLOW_FAST_MATH\"\n\
         #endif\n\
         #endif\n\n"
    )
}

/// Generates C for `policy`; fails only if a constant or bound overflows the chosen type.
pub fn emit_c(policy: &PolicyFile, options: &COptions) -> Result<CFiles, EmitError> {
    check_representable(policy, options.float)?;
    let name = options.name.as_str();
    let upper = name.to_ascii_uppercase();
    let float = options.float;
    let math = options.math;
    let s = spell(float);
    let n_in = policy.observation_size;
    let n_out = policy.action_bounds.len();
    let lines: Vec<StraightLine> = policy.actions.iter().map(|e| straight_line(e, float)).collect();
    let max_live = lines.iter().map(|l| l.max_live).max().unwrap_or(0);
    let ram = max_live * float.bytes();
    let formulas = policy.formulas();
    let mut functions: Vec<&str> = Vec::new();
    for line in &lines {
        for step in &line.steps {
            if let Some(f) = function(step.op, float, math) {
                if !functions.contains(&f) {
                    functions.push(f);
                }
            }
        }
    }
    functions.sort_unstable();

    let mut about = String::new();
    about.push_str(&format!(
        "/* Generated by dsp-codegen {} from a dsp policy. Do not edit.\n *\n",
        env!("CARGO_PKG_VERSION")
    ));
    if let Some(env) = &policy.env {
        about.push_str(&format!(" * Environment: {env}\n"));
    }
    about.push_str(&format!(" * Observation: {n_in} values, obs[0] is s1. Action: {n_out} value(s).\n"));
    for (i, (formula, (lo, hi))) in formulas.iter().zip(&policy.action_bounds).enumerate() {
        about.push_str(&format!(
            " *   a{} = {formula}\n *        clipped to [{}, {}]\n",
            i + 1,
            float.literal_digits(*lo),
            float.literal_digits(*hi)
        ));
    }
    about.push_str(&format!(
        " *\n * Semantics (dsp docs/semantics.md): IEEE-754 {} arithmetic; an action that is\n \
         * NaN or infinite becomes 0, then it is clipped to its bounds.\n \
         * RAM: at most {ram} bytes of temporaries per call ({max_live} x {}); no heap, no recursion.\n",
        s.ty, s.ty
    ));
    about.push_str(match (math, functions.is_empty()) {
        (Math::Exact, false) => {
            " * Math: exact. Link libdsp_math.a (cargo build --release -p dsp-math [--target ...]),\n \
             * which computes these functions as dsp-runtime does; the actions are the runtime's, bit\n \
             * for bit, wherever C evaluates each IEEE operation as written (tested: gcc and clang,\n \
             * -O0 to -O3, -march=native; -ffast-math and excess precision are refused).\n */\n"
        }
        (Math::Exact, true) => {
            " * Math: exact, and this policy calls no library function (nothing to link). The actions\n \
             * are the runtime's, bit for bit, wherever C evaluates each IEEE operation as written\n \
             * (tested: gcc and clang, -O0 to -O3, -march=native; -ffast-math and excess precision\n \
             * are refused).\n */\n"
        }
        (Math::Platform, false) => {
            " * Math: platform. Link -lm. The platform's sinf, expf, ... are not the runtime's: actions\n \
             * can differ from the scored ones, by an amount with no useful bound (docs/semantics.md).\n */\n"
        }
        (Math::Platform, true) => {
            " * Math: platform, and this policy calls no library function: the actions are the\n \
             * runtime's, bit for bit, as with exact math.\n */\n"
        }
    });

    let guard = format!("{upper}_H");
    let mut header = about.clone();
    header.push_str(&format!("#ifndef {guard}\n#define {guard}\n\n"));
    header.push_str(&format!(
        "#define {upper}_OBS_SIZE {n_in}\n#define {upper}_ACT_SIZE {n_out}\n#define {upper}_RAM_BYTES {ram}\n\n"
    ));

    let signature = format!("void {name}_act(const {ty} obs[{n_in}], {ty} act[{n_out}])", ty = s.ty);
    let mut body = String::new();
    if !functions.is_empty() && math == Math::Exact {
        body.push_str("/* dsp-math (libdsp_math.a): the runtime's own functions. */\n");
        for f in &functions {
            body.push_str(&format!("{ty} {f}({ty} x);\n", ty = s.ty));
        }
        body.push('\n');
    }
    body.push_str(&format!(
        "static inline {ty} {name}_from_bits({bits} b) {{\n    {ty} x;\n    memcpy(&x, &b, sizeof x);\n    return x;\n}}\n\n\
         /* Bits as a signed integer ordered as the values are (+0 and -0 equal). */\n\
         static inline {key} {name}_key({bits} b) {{\n    return (b & {sign}) != 0 ? -({key})(b & ~{sign}) : ({key})b;\n}}\n\n\
         /* The runtime's finish_action on the bits, in integer operations only, so that no\n \
         * floating-point optimization can remove it: NaN or infinite becomes +0, then the value\n \
         * is clipped to [low, high] (given as bits). */\n\
         static inline {ty} {name}_finish({ty} x, {bits} low, {bits} high) {{\n    {bits} b;\n    memcpy(&b, &x, sizeof b);\n    \
         if ((b & {mask}) == {mask}) {{\n        b = 0;\n    }}\n    \
         if ({name}_key(b) < {name}_key(low)) {{\n        b = low;\n    }} else if ({name}_key(b) > {name}_key(high)) {{\n        b = high;\n    }}\n    \
         return {name}_from_bits(b);\n}}\n\n",
        ty = s.ty, bits = s.bits, key = s.key, sign = s.sign_mask, mask = s.exponent_mask
    ));
    if lines.iter().any(|l| l.steps.iter().any(|s| s.op == Op::Neg)) {
        body.push_str(&format!(
            "/* -x: the sign bit flipped, also of zero and NaN. */\n\
             static inline {ty} {name}_neg({ty} x) {{\n    {bits} b;\n    memcpy(&b, &x, sizeof b);\n    return {name}_from_bits(b ^ {sign});\n}}\n\n",
            ty = s.ty,
            bits = s.bits,
            sign = s.sign_mask
        ));
    }
    // GCC contracts a*b+c into an FMA across statements in its GNU modes (-ffp-contract=fast,
    // the default there) and ignores the STDC pragma; its optimize attribute turns that off for
    // this function. clang honours the pragmas, which also turn off reassociation and the other
    // value-changing optimizations that clang 14 enables without predefining a macro.
    // clang's -ffp-contract=fast fuses across statements whatever the pragmas say (clang's
    // documentation of -ffp-contract); a product held in a volatile object is rounded before an
    // addition can use it. Only under clang: gcc's attribute suffices there.
    let products = lines.iter().any(|l| l.steps.iter().any(|s| matches!(s.op, Op::Mul | Op::Square)));
    if products {
        body.push_str(&format!(
            "/* clang's -ffp-contract=fast ignores the pragmas below: a product in a volatile object is\n \
             * rounded before any addition uses it. */\n\
             #if defined(__clang__)\n#define {upper}_PRODUCT volatile\n#else\n#define {upper}_PRODUCT\n#endif\n\n"
        ));
    }
    body.push_str(
        "#if defined(__GNUC__) && !defined(__clang__)\n__attribute__((optimize(\"fp-contract=off\")))\n#endif\n",
    );
    let storage = if options.single_header { "static inline " } else { "" };
    body.push_str(&format!("{storage}{signature} {{\n"));
    body.push_str("#if defined(__clang__)\n#pragma STDC FP_CONTRACT OFF\n#pragma float_control(precise, on)\n#endif\n");
    let reads_obs = policy.actions.iter().any(|e| e.terms().iter().any(|t| matches!(t, crate::expr::Term::Input(_))));
    if !reads_obs {
        body.push_str("    (void)obs; /* the policy reads no observation */\n");
    }
    for (i, (line, (lo, hi))) in lines.iter().zip(&policy.action_bounds).enumerate() {
        body.push_str(&format!("    {{ /* a{} = {} */\n", i + 1, formulas[i]));
        for (k, step) in line.steps.iter().enumerate() {
            let args: Vec<String> = step.args.iter().map(|&a| operand(a, float, name)).collect();
            let qualifier =
                if matches!(step.op, Op::Mul | Op::Square) { format!("{upper}_PRODUCT ") } else { String::new() };
            body.push_str(&format!(
                "        {qualifier}const {} t{k} = {};\n",
                s.ty,
                step_expression(step.op, &args, float, math, name)
            ));
        }
        body.push_str(&format!(
            "        act[{i}] = {name}_finish({}, {}, {}); /* [{}, {}] */\n    }}\n",
            operand(line.result, float, name),
            bits_literal(float.round(*lo), float),
            bits_literal(float.round(*hi), float),
            float.literal_digits(*lo),
            float.literal_digits(*hi)
        ));
    }
    body.push_str("}\n");
    if products {
        body.push_str(&format!("\n#undef {upper}_PRODUCT\n"));
    }

    let math_h = if math == Math::Platform && !functions.is_empty() { "#include <math.h>\n" } else { "" };
    let includes = format!("#include <float.h>\n{math_h}#include <stdint.h>\n#include <string.h>\n\n");
    let cplusplus_open = "#ifdef __cplusplus\nextern \"C\" {\n#endif\n\n";
    let cplusplus_close = "#ifdef __cplusplus\n}\n#endif\n\n";
    let header_name = options.header_name.clone().unwrap_or_else(|| format!("{name}.h"));
    let source_name = match header_name.strip_suffix(".h") {
        Some(stem) => format!("{stem}.c"),
        None => format!("{name}.c"),
    };
    if options.single_header {
        header.push_str(&includes);
        header.push_str(&checks(name, &upper, float));
        header.push_str(cplusplus_open);
        header.push_str(&body);
        header.push('\n');
        header.push_str(cplusplus_close);
        header.push_str(&format!("#endif /* {guard} */\n"));
        Ok(CFiles { header_name, header, source_name, source: None })
    } else {
        header.push_str(cplusplus_open);
        header.push_str(&format!("/* Computes the actions for one observation. */\n{signature};\n\n"));
        header.push_str(cplusplus_close);
        header.push_str(&format!("#endif /* {guard} */\n"));
        let mut source = about;
        source.push_str(&format!("#include \"{header_name}\"\n\n"));
        source.push_str(&includes);
        source.push_str(&checks(name, &upper, float));
        source.push_str(&body);
        Ok(CFiles { header_name, header, source_name, source: Some(source) })
    }
}
