//! Anchor policies: any policy S -> A that supplies the action dimensions not yet symbolic
//! while a multi-action policy is found one dimension at a time (docs/method.md section 8).
//!
//! [`MlpAnchor`] reads the plain neural-network format `dsp-anchor-mlp/1` (dense layers, relu or
//! linear, tanh squashing scaled to the action bounds), the format the paper's pre-trained
//! anchors were converted to.

use serde::Deserialize;

use crate::env::EnvSpec;

/// Why an anchor file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum AnchorError {
    /// The text is not JSON of the file's shape (a field missing or of the wrong type).
    #[error("not a dsp-anchor-mlp/1 file: {0}")]
    NotJson(#[source] serde_json::Error),
    /// The `format` field names another format; it holds that name.
    #[error("format {0:?}: expected \"dsp-anchor-mlp/1\"")]
    Format(String),
    /// A feature of the format this loader does not implement: a field, with its value.
    #[error("{field}{value} is not supported")]
    Unsupported {
        /// The field's JSON path, e.g. `output.squash`.
        field: &'static str,
        /// The value, formatted to follow the field in the message (` "sigmoid"`), or empty.
        value: String,
    },
    /// A layer's content, at `layers[layer]`.
    #[error("layers[{layer}]{problem}")]
    Layer {
        /// The index of the layer in `layers`.
        layer: usize,
        /// What is wrong, formatted to follow `layers[k]`: a field path and the problem.
        problem: String,
    },
    /// The last layer's width or the number of output bounds is not `act_dim`.
    #[error("the last layer has {outputs} outputs and the bounds {bounds}, for act_dim {act_dim}")]
    Output {
        /// The width of the last layer (`obs_dim` when there are no layers).
        outputs: usize,
        /// How many `output.low` bounds the file gives.
        bounds: usize,
        /// The action size the file declares.
        act_dim: usize,
    },
    /// The anchor does not fit the environment it is used in.
    #[error("the anchor (trained on {trained_on}) {reads_or_writes} {count} {what}; {env} has {env_count}")]
    DoesNotFit {
        /// The `env` the file says the anchor was trained on.
        trained_on: String,
        /// `reads` (observations do not fit) or `writes` (actions do not fit).
        reads_or_writes: &'static str,
        /// How many values the anchor reads (without the time feature) or writes.
        count: usize,
        /// `observations` or `actions`.
        what: &'static str,
        /// The qualified id of the environment it was used in.
        env: String,
        /// How many the environment has.
        env_count: usize,
    },
}

#[derive(Deserialize)]
struct MlpFile {
    format: String,
    env: String,
    obs_dim: usize,
    act_dim: usize,
    time_feature: bool,
    max_episode_steps: usize,
    #[serde(default)]
    obs_normalization: Option<serde_json::Value>,
    layers: Vec<LayerFile>,
    output: OutputFile,
}

#[derive(Deserialize)]
struct LayerFile {
    activation: String,
    /// Rows of the weight matrix, as decimal numbers.
    #[serde(default)]
    weight: Option<Vec<Vec<f64>>>,
    /// The same matrix packed: the float32 values, row after row, little-endian, in base64.
    /// Lossless for the anchors, whose weights are float32, and a quarter the size.
    #[serde(default)]
    weight_f32: Option<String>,
    bias: Vec<f64>,
}

#[derive(Deserialize)]
struct OutputFile {
    squash: String,
    low: Vec<f64>,
    high: Vec<f64>,
}

/// One dense layer, `y = act(W x + b)`, with `W` row-major (`outputs x inputs`).
#[derive(Clone, Debug)]
struct Dense {
    inputs: usize,
    weight: Vec<f64>,
    bias: Vec<f64>,
    relu: bool,
    /// `W` transposed (`inputs x outputs`) in f32, for the batched path.
    weight_t32: Vec<f32>,
    bias32: Vec<f32>,
}

/// Decodes standard base64 (RFC 4648, with padding).
fn base64(text: &str) -> Option<Vec<u8>> {
    let value = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let bytes = text.trim_end_matches('=').as_bytes();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let mut n = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            n |= value(c)? << (18 - 6 * i);
        }
        let produced = chunk.len() * 6 / 8;
        out.extend_from_slice(&n.to_be_bytes()[1..1 + produced]);
    }
    Some(out)
}

/// A multilayer perceptron policy in the `dsp-anchor-mlp/1` format.
#[derive(Clone, Debug)]
pub struct MlpAnchor {
    env: String,
    obs_dim: usize,
    act_dim: usize,
    time_feature: bool,
    max_episode_steps: usize,
    layers: Vec<Dense>,
    low: Vec<f64>,
    high: Vec<f64>,
}

impl MlpAnchor {
    /// Reads and checks a `dsp-anchor-mlp/1` document.
    pub fn from_json(text: &str) -> Result<MlpAnchor, AnchorError> {
        let file: MlpFile = serde_json::from_str(text).map_err(AnchorError::NotJson)?;
        if file.format != "dsp-anchor-mlp/1" {
            return Err(AnchorError::Format(file.format));
        }
        if file.obs_normalization.as_ref().is_some_and(|v| !v.is_null()) {
            return Err(AnchorError::Unsupported { field: "obs_normalization", value: String::new() });
        }
        if file.output.squash != "tanh" {
            return Err(AnchorError::Unsupported {
                field: "output.squash",
                value: format!(" {:?}", file.output.squash),
            });
        }
        // `obs_dim` is the network's input width, the time feature included.
        let mut inputs = file.obs_dim;
        let mut layers = Vec::new();
        for (k, layer) in file.layers.iter().enumerate() {
            let relu = match layer.activation.as_str() {
                "relu" => true,
                "linear" => false,
                other => {
                    return Err(AnchorError::Layer {
                        layer: k,
                        problem: format!(".activation {other:?}: expected \"relu\" or \"linear\""),
                    });
                }
            };
            let outputs = layer.bias.len();
            let weight: Vec<f64> = match (&layer.weight, &layer.weight_f32) {
                (Some(rows), None) => {
                    if rows.iter().any(|row| row.len() != inputs) || rows.len() != outputs {
                        return Err(AnchorError::Layer {
                            layer: k,
                            problem: format!(": weight is not {outputs} x {inputs} with a bias per row"),
                        });
                    }
                    rows.concat()
                }
                (None, Some(packed)) => {
                    let bytes = base64(packed)
                        .ok_or_else(|| AnchorError::Layer { layer: k, problem: ".weight_f32: not base64".into() })?;
                    if bytes.len() != 4 * outputs * inputs {
                        return Err(AnchorError::Layer {
                            layer: k,
                            problem: format!(".weight_f32: {} bytes for {outputs} x {inputs} floats", bytes.len()),
                        });
                    }
                    bytes.chunks_exact(4).map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))).collect()
                }
                _ => {
                    return Err(AnchorError::Layer {
                        layer: k,
                        problem: ": give exactly one of weight and weight_f32".into(),
                    });
                }
            };
            let mut weight_t32 = vec![0.0f32; inputs * outputs];
            for o in 0..outputs {
                for i in 0..inputs {
                    weight_t32[i * outputs + o] = weight[o * inputs + i] as f32;
                }
            }
            let bias32 = layer.bias.iter().map(|&b| b as f32).collect();
            layers.push(Dense { inputs, weight, bias: layer.bias.clone(), relu, weight_t32, bias32 });
            inputs = outputs;
        }
        if inputs != file.act_dim || file.output.low.len() != file.act_dim || file.output.high.len() != file.act_dim {
            return Err(AnchorError::Output { outputs: inputs, bounds: file.output.low.len(), act_dim: file.act_dim });
        }
        Ok(MlpAnchor {
            env: file.env,
            obs_dim: file.obs_dim,
            act_dim: file.act_dim,
            time_feature: file.time_feature,
            max_episode_steps: file.max_episode_steps,
            layers,
            low: file.output.low,
            high: file.output.high,
        })
    }

    /// The environment the anchor was trained on.
    pub fn env(&self) -> &str {
        &self.env
    }

    /// The observation values the network reads from the environment: its input width less
    /// the time feature, which [`MlpAnchor::act`] appends unless the observation carries it.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim - usize::from(self.time_feature)
    }

    /// The network's input from an observation: the observation itself when it already ends
    /// with the time feature (dsp's Bullet environments append it), else the observation and
    /// `1 - t/max_episode_steps`.
    fn input<'o>(&self, obs: &'o [f64], t: usize) -> impl Iterator<Item = f64> + 'o {
        let carried = obs.len() >= self.obs_dim;
        let own = if carried { self.obs_dim } else { self.obs_dim() };
        let time = (self.time_feature && !carried).then(|| 1.0 - t as f64 / self.max_episode_steps as f64);
        obs[..own].iter().copied().chain(time)
    }

    /// Checks that the anchor reads and writes what the environment `spec` has.
    pub fn check_fits(&self, spec: &EnvSpec) -> Result<(), AnchorError> {
        let n = spec.observation_size;
        if n != self.obs_dim && n != self.obs_dim() {
            return Err(AnchorError::DoesNotFit {
                trained_on: self.env.clone(),
                reads_or_writes: "reads",
                count: self.obs_dim(),
                what: "observations",
                env: spec.qualified_id(),
                env_count: n,
            });
        }
        if spec.action_size() != self.act_dim {
            return Err(AnchorError::DoesNotFit {
                trained_on: self.env.clone(),
                reads_or_writes: "writes",
                count: self.act_dim,
                what: "actions",
                env: spec.qualified_id(),
                env_count: spec.action_size(),
            });
        }
        Ok(())
    }

    /// The number of actions the network writes, one per action dimension of its environment.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Whether the network reads `1 - t/max_episode_steps` after the observation.
    pub fn time_feature(&self) -> bool {
        self.time_feature
    }

    /// The actions for `lanes` observations at once (`obs`: lane after lane), all at step `t`,
    /// into `out` (`lanes * act_dim`): the fast path training uses.
    ///
    /// Float32 and batched: each layer is one matrix product over the lanes, with inner loops
    /// over contiguous outputs that the compiler vectorizes. It differs from [`MlpAnchor::act`]
    /// by float32 rounding (about 1e-6 on the recorded test inputs, as the networks were
    /// trained and run in float32).
    pub fn act_lanes(&self, lanes: usize, obs: &[f64], t: usize, out: &mut [f64], scratch: &mut AnchorScratch) {
        let n_obs = obs.len() / lanes.max(1);
        scratch.a.clear();
        for lane in 0..lanes {
            let input = self.input(&obs[lane * n_obs..(lane + 1) * n_obs], t);
            scratch.a.extend(input.map(|v| v as f32));
        }
        let mut inputs = self.obs_dim;
        for layer in &self.layers {
            let outputs = layer.bias32.len();
            scratch.b.clear();
            scratch.b.resize(lanes * outputs, 0.0);
            for lane in 0..lanes {
                let x = &scratch.a[lane * inputs..(lane + 1) * inputs];
                let y = &mut scratch.b[lane * outputs..(lane + 1) * outputs];
                y.copy_from_slice(&layer.bias32);
                for (i, &xi) in x.iter().enumerate() {
                    if xi != 0.0 {
                        let row = &layer.weight_t32[i * outputs..(i + 1) * outputs];
                        for (yo, w) in y.iter_mut().zip(row) {
                            *yo += xi * w;
                        }
                    }
                }
                if layer.relu {
                    for yo in y.iter_mut() {
                        *yo = yo.max(0.0);
                    }
                }
            }
            std::mem::swap(&mut scratch.a, &mut scratch.b);
            inputs = outputs;
        }
        for lane in 0..lanes {
            for k in 0..self.act_dim {
                let (lo, hi) = (self.low[k], self.high[k]);
                let y = f64::from(scratch.a[lane * self.act_dim + k]);
                let a = lo + (y.tanh() + 1.0) / 2.0 * (hi - lo);
                out[lane * self.act_dim + k] = a.max(lo).min(hi);
            }
        }
    }

    /// The actions for `obs` at step `t` of an episode (t = 0 at reset), into `out`.
    ///
    /// Float64, each dot product summed left to right before the bias is added, and tanh from
    /// the platform's math library: the order the reference forward pass uses, so recorded
    /// anchor actions reproduce bit for bit.
    pub fn act(&self, obs: &[f64], t: usize, out: &mut [f64]) {
        let mut h: Vec<f64> = self.input(obs, t).collect();
        for layer in &self.layers {
            h = layer
                .weight
                .chunks_exact(layer.inputs)
                .zip(&layer.bias)
                .map(|(row, b)| {
                    let mut sum = 0.0;
                    for (w, x) in row.iter().zip(&h) {
                        sum += w * x;
                    }
                    let y = sum + b;
                    if layer.relu { y.max(0.0) } else { y }
                })
                .collect();
        }
        for (i, (slot, y)) in out.iter_mut().zip(h).enumerate() {
            let (lo, hi) = (self.low[i], self.high[i]);
            let a = lo + (y.tanh() + 1.0) / 2.0 * (hi - lo);
            *slot = a.max(lo).min(hi);
        }
    }
}

/// Buffers for [`MlpAnchor::act_lanes`], reused from step to step.
#[derive(Clone, Debug, Default)]
pub struct AnchorScratch {
    a: Vec<f32>,
    b: Vec<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_decodes() {
        assert_eq!(base64("AAAAAA==").unwrap(), [0, 0, 0, 0]);
        assert_eq!(base64("aGVsbG8=").unwrap(), b"hello");
        assert_eq!(base64("aGVsbG8h").unwrap(), b"hello!");
        assert!(base64("a$==").is_none());
    }
}
