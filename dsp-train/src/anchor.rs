//! Anchor policies: any policy S -> A that supplies the action dimensions not yet symbolic
//! while a multi-action policy is found one dimension at a time (method.md section 8).
//!
//! [`MlpAnchor`] reads the plain neural-network format `dsp-anchor-mlp/1` (dense layers, relu or
//! linear, tanh squashing scaled to the action bounds), the format the paper's pre-trained
//! anchors were converted to.

use serde::Deserialize;

/// Why an anchor file could not be used.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AnchorError(pub String);

impl std::fmt::Display for AnchorError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for AnchorError {}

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
    weight: Vec<Vec<f64>>,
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
        let file: MlpFile =
            serde_json::from_str(text).map_err(|e| AnchorError(format!("not a dsp-anchor-mlp/1 file: {e}")))?;
        if file.format != "dsp-anchor-mlp/1" {
            return Err(AnchorError(format!("format {:?}: expected \"dsp-anchor-mlp/1\"", file.format)));
        }
        if file.obs_normalization.as_ref().is_some_and(|v| !v.is_null()) {
            return Err(AnchorError("obs_normalization is not supported (no anchor uses it)".into()));
        }
        if file.output.squash != "tanh" {
            return Err(AnchorError(format!("output.squash {:?}: only \"tanh\" is supported", file.output.squash)));
        }
        let mut inputs = file.obs_dim + usize::from(file.time_feature);
        let mut layers = Vec::new();
        for (k, layer) in file.layers.iter().enumerate() {
            let relu = match layer.activation.as_str() {
                "relu" => true,
                "linear" => false,
                other => {
                    return Err(AnchorError(format!(
                        "layers[{k}].activation {other:?}: expected \"relu\" or \"linear\""
                    )));
                }
            };
            if layer.weight.iter().any(|row| row.len() != inputs) || layer.weight.len() != layer.bias.len() {
                return Err(AnchorError(format!(
                    "layers[{k}]: weight is not {} x {inputs} with a bias per row",
                    layer.bias.len()
                )));
            }
            layers.push(Dense { inputs, weight: layer.weight.concat(), bias: layer.bias.clone(), relu });
            inputs = layer.bias.len();
        }
        if inputs != file.act_dim || file.output.low.len() != file.act_dim || file.output.high.len() != file.act_dim {
            return Err(AnchorError(format!(
                "the last layer has {inputs} outputs and the bounds {}, for act_dim {}",
                file.output.low.len(),
                file.act_dim
            )));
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

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Whether the network reads `1 - t/max_episode_steps` after the observation.
    pub fn time_feature(&self) -> bool {
        self.time_feature
    }

    /// The actions for `obs` at step `t` of an episode (t = 0 at reset), into `out`.
    ///
    /// Float64, each dot product summed left to right before the bias is added, and tanh from
    /// the platform's math library: the order the reference forward pass uses, so recorded
    /// anchor actions reproduce bit for bit.
    pub fn act(&self, obs: &[f64], t: usize, out: &mut [f64]) {
        let mut h: Vec<f64> = obs[..self.obs_dim].to_vec();
        if self.time_feature {
            h.push(1.0 - t as f64 / self.max_episode_steps as f64);
        }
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
