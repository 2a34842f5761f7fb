#!/usr/bin/env python3
"""Converts a Stable-Baselines3 policy (TD3, DDPG or SAC, MlpPolicy) into the plain
network format dsp reads, dsp-anchor-mlp/1, so that it can anchor a dsp search.

    python3 -m venv venv && venv/bin/pip install stable-baselines3
    venv/bin/python dsp-train/scripts/sb3_to_anchor.py model.zip ENV_ID out.json [--time-feature]

What is written is the deterministic actor, what `model.predict(obs, deterministic=True)`
computes: the hidden layers (ReLU, or whatever activation the policy was built with if it is
ReLU or identity), the last linear layer, tanh squashing (TD3/DDPG: the actor's final tanh;
SAC: tanh of the mean), and SB3's `unscale_action` to the action bounds. Observation
normalization (VecNormalize) is not supported: run the network on raw observations.
Pass --time-feature if the policy was trained with a TimeFeatureWrapper (the observation then
ends with 1 - t/max_episode_steps).
"""
import argparse
import hashlib
import json
import sys


def linear_layers(module):
    import torch.nn as nn

    layers = []
    pending = None
    for m in module.modules():
        if isinstance(m, nn.Linear):
            if pending is not None:
                layers.append((pending, "linear"))
            pending = m
        elif isinstance(m, nn.ReLU) and pending is not None:
            layers.append((pending, "relu"))
            pending = None
        elif isinstance(m, (nn.Tanh, nn.Identity)) and pending is not None:
            layers.append((pending, "linear"))
            pending = None
        elif isinstance(m, (nn.Sigmoid, nn.ELU, nn.LeakyReLU, nn.GELU)):
            sys.exit(f"unsupported activation {type(m).__name__}: dsp-anchor-mlp/1 has relu and linear")
    if pending is not None:
        layers.append((pending, "linear"))
    return layers


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model")
    p.add_argument("env_id")
    p.add_argument("out")
    p.add_argument("--time-feature", action="store_true")
    p.add_argument("--max-episode-steps", type=int, default=1000)
    a = p.parse_args()

    from stable_baselines3 import DDPG, SAC, TD3

    model = None
    for cls in (TD3, SAC, DDPG):
        try:
            model = cls.load(a.model, device="cpu")
            break
        except Exception:
            continue
    if model is None:
        sys.exit(f"{a.model}: not a TD3, SAC or DDPG model")
    actor = model.policy.actor
    if isinstance(model, SAC):
        modules = list(linear_layers(actor.latent_pi)) + [(actor.mu, "linear")]
        algorithm = "sac"
    else:
        modules = linear_layers(actor.mu)
        algorithm = "td3" if isinstance(model, TD3) else "ddpg"
    space = model.action_space
    obs_dim = model.observation_space.shape[0] - (1 if a.time_feature else 0)
    doc = {
        "format": "dsp-anchor-mlp/1",
        "env": a.env_id,
        "source": f"stable-baselines3 {algorithm} model {a.model}",
        "source_sha256": hashlib.sha256(open(a.model, "rb").read()).hexdigest(),
        "algorithm": algorithm,
        "obs_dim": obs_dim,
        "time_feature": a.time_feature,
        "max_episode_steps": a.max_episode_steps,
        "obs_normalization": None,
        "act_dim": space.shape[0],
        "layers": [
            {"activation": act, "weight": layer.weight.detach().double().tolist(), "bias": layer.bias.detach().double().tolist()}
            for layer, act in modules
        ],
        "output": {"squash": "tanh", "low": [float(v) for v in space.low], "high": [float(v) for v in space.high]},
    }
    with open(a.out, "w") as f:
        json.dump(doc, f)
    print(f"wrote {a.out}: {len(modules)} layers, {obs_dim} inputs{' + time feature' if a.time_feature else ''}, {space.shape[0]} actions")


if __name__ == "__main__":
    main()
