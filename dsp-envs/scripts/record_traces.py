#!/usr/bin/env python3
"""Record reference trajectories from the real Python benchmark environments.

The JSON files written here are the test data for the Rust parity tests of the
native environments in ``dsp-train``.  Every number in them comes from the real
reference implementation (gym 0.15.4 as pinned by the paper's code, or
Gymnasium 1.x); nothing is simulated by this script itself.

Output: ``dsp-envs/tests/traces/<stack>/<EnvId>.json`` (format ``dsp-trace/1``,
described at the end of this docstring).

Reference stacks (virtualenvs live OUTSIDE the repository)
----------------------------------------------------------
Below, ``$OLDGYM`` and ``$GYMNASIUM`` stand for the two virtualenvs'
directories, ``$DSO_CARTPOLE`` for a file and ``$ANCHORS`` for a directory
(see "Regenerating every trace file"), all of your choice outside the
repository.

gym-0.15.4 (the paper's stack; old 4-tuple API, numpy 1.x)::

    python3 -m venv $OLDGYM
    $OLDGYM/bin/pip install "setuptools<58" "wheel<0.40" "numpy<2"
    $OLDGYM/bin/pip install --no-build-isolation gym==0.15.4 box2d==2.3.10 pybullet==3.2.7
    $OLDGYM/bin/pip install "numpy<2"

  pybullet 3.2.7 provides the Bullet envs (its ``pybullet_envs`` package);
  they are recorded only in this stack.

gymnasium-1 (current stack; numpy 2.x)::

    python3 -m venv $GYMNASIUM
    $GYMNASIUM/bin/pip install gymnasium numpy "gymnasium[box2d]" pybullet

DSO's continuous cart-pole (gym-0.15.4 stack only)
--------------------------------------------------
``CartPoleContinuous-v0`` is not part of gym.  It is the class
``CustomCartPoleContinuousEnv`` from the file
``dso/dso/task/control/envs/continuous_cartpole.py`` of the public repository
github.com/dso-org/deep-symbolic-optimization (BSD-3-Clause; checked against
commit d652666ea2ea2679ce3d68e554bf2092147ddec1, file blob 70ae899c8267...).
Download that single file to a place outside this repository
(``$DSO_CARTPOLE``), and pass its path with ``--dso-cartpole``.  The script
registers it the way DSO does (``max_episode_steps=1000``,
``reward_threshold=995``).  Do not copy the file
into this repository.

Regenerating every trace file
-----------------------------
From the repository root::

    $OLDGYM/bin/python dsp-envs/scripts/record_traces.py \\
        --stack gym-0.15.4 --dso-cartpole $DSO_CARTPOLE --anchors $ANCHORS
    $GYMNASIUM/bin/python dsp-envs/scripts/record_traces.py --stack gymnasium-1

Options: ``--out DIR`` (default: ``<script dir>/../tests/traces``),
``--anchors DIR`` (optional: a directory of ``dsp-anchor-mlp/1`` policy files
searched before the shipped ones, ``<script dir>/../anchors``), ``--only
ENVID`` (repeatable; record a subset).  The shipped anchors drive every
environment but the two Bullet pendula, whose anchors (DSO's TD3 models for
``InvertedPendulumSwingupBulletEnv-v0`` and
``InvertedDoublePendulumBulletEnv-v0``, converted to ``dsp-anchor-mlp/1``)
are not in the repository: ``$ANCHORS`` is a directory holding them.  Packed
(``weight_f32``) and unpacked (``weight``) files give the same actions, the
packed weights being the float32 values exactly.
The output is deterministic: the same command in the same venv gives the same
bytes.  A summary (episodes, steps, returns) and the seeding self-checks are
printed to stdout; the script exits non-zero if a self-check fails.

What is recorded
----------------
* Every env is built with ``gym.make`` (so the TimeLimit applies).  A fresh env
  is made for every episode, so each episode depends only on (seed, driver).
  This matters: gym 0.15.4's LunarLander-v2 and BipedalWalker-v2 keep their
  Box2D world across resets, and with one reused env some later episodes come
  out differently (LunarLander anchor, seeds 0..99: 8 of 100 returns differ,
  mean 268.38 reused vs 268.41 fresh).  A native env that builds a new world
  at every reset should match these traces.  (HopperBulletEnv is recorded on
  an env reset once before; see "The Bullet envs" below.)
* Seeding: gym-0.15.4 ``env.seed(k); env.reset()``; gymnasium-1
  ``env.reset(seed=k)``.
* Actions are float64 numpy arrays of the action-space shape, passed to
  ``env.step`` unchanged and recorded exactly.  (Envs clip internally as the
  reference does; LunarLander-v2 then casts to float32 internally.  In the
  Gymnasium stack the action dtype matters for some envs under numpy 2 / NEP 50,
  e.g. MountainCarContinuous does float64 arithmetic on its float32 state when
  given float64 actions, so the traces say ``"action_dtype": "float64"``.)
* Drivers:
  - ``anchor``: the pre-trained MLP (``<paper env>.json`` in the anchor
    directories, schema ``dsp-anchor-mlp/1``) in float64: h <- act(W h + b) for each layer
    (relu hidden layers, linear last layer), a = low + (tanh(y) + 1) / 2 *
    (high - low), then clipped to [low, high].  The dot products are summed
    sequentially, left to right (j = 0, 1, ...), then the bias is added; tanh is
    the C library's (``math.tanh``).  A port that does the same reproduces the
    actions bit for bit; the actions are recorded anyway.  An anchor trained
    with DSO's time feature (``"time_feature": true``) reads the observation
    followed by ``1 - t/max_episode_steps``, t the steps since the reset.
  - ``random``: ``numpy.random.RandomState(12345 + seed).uniform(low, high)``
    each step over the action box (never the env's RNG).
  - ``zero``: all-zero actions.
* Observations are written as returned by the env; float32 values are written
  as their exact float64 value.  ``obs_dtype`` gives the env's dtype.
* Floats are written with ``repr(float(x))`` (round-trips exactly); JSON is
  compact, keys in a fixed order.

The Bullet envs (gym-0.15.4 stack: pybullet_envs from pybullet 3.2.7)
---------------------------------------------------------------------
``InvertedPendulumSwingupBulletEnv-v0``, ``InvertedDoublePendulumBulletEnv-v0``
and ``HopperBulletEnv-v0`` are recorded as ``gym.make`` returns them, i.e.
WITHOUT DSO's TimeFeatureWrapper: observations are the raw pybullet_envs ones
(5, 9 and 15 values).  The Hopper anchor was trained with the time feature, so
its driver appends ``1 - t/1000`` (t = steps since reset) to the observation
it reads, as the wrapper would; the pendulum anchors read the raw observation.

A pybullet_envs env behaves differently in its first episode and in every
later one in one respect: HopperBulletEnv adds the floor to the robot's parts
only after the first reset has computed its observation, so the first
episode's initial potential (and so its first reward) averages 10 parts where
every later episode averages 11.  Everything else is identical, and later
episodes do not depend on which episodes came before (checked below).  DSO
keeps one env for all its episodes, so the Hopper trajectories here are
recorded on a *warm* env: a fresh env that has already been reset once with
``WARMUP_SEED`` (``"env_history": "warm"``).  One fresh-env Hopper episode is
kept as well (``"env_history": "fresh"``) to document the difference.  For the
pendulums fresh and warm episodes are identical (checked below), and they are
recorded fresh like the other envs.  Self-checks (printed; failure exits
non-zero): the first anchor episode of each Bullet env is re-run after a
different warm-up (another seed and 50 random steps) and must come out
identical, and for the pendulums it must also equal the fresh-env episode.

File format ``dsp-trace/1``::

    {"format": "dsp-trace/1", "env": <EnvId>, "stack": <stack>,
     "make": {"id": <id given to gym.make>, "kwargs": {...}},
     "versions": {"python", "numpy", "gym" | "gymnasium", "box2d",
                  ["pybullet"]},
     "obs_dtype": "float32" | "float64", "action_dtype": "float64",
     "anchor": <anchor file name>,
     "initial_states": [{"seed", "obs", ["state"]}, ...],
     "episodes": [{"seed", "driver", ["env_history"], "actions", "obs",
                   "rewards", "terminated", "truncated"}, ...],
     ["returns": [{"driver", "first_seed", "episodes", "returns", "lengths"}]]}

``initial_states[i].state`` is ``env.unwrapped.state`` as float64 right after
the reset (classic-control envs only; Box2D and Bullet envs have no such
state).  ``env_history`` (Bullet envs only) is ``"fresh"`` or ``"warm"``, see
above; initial states of a warm env are taken on a warm env too.
``episodes[i].obs[0]`` is the reset observation and ``obs[t + 1]`` the one
returned by step t, so ``len(obs) == len(actions) + 1``.  An episode whose last
``terminated`` and ``truncated`` are both false was cut short on purpose
(BipedalWalker: the first 200 steps only; the swing-up's zero-action episode:
200 steps).  ``returns`` blocks hold full
episodes for seeds first_seed .. first_seed + episodes - 1; a return is the
float64 sum of the step rewards in step order.
"""

import argparse
import base64
import importlib.util
import json
import math
import os
import platform
import struct
import sys

import numpy as np

FORMAT = "dsp-trace/1"
INITIAL_STATE_SEEDS = [0, 1, 2, 3, 4, 42, 1000000]
RANDOM_DRIVER_SEED_OFFSET = 12345
# The shipped anchors (dsp-train/anchors), searched after any --anchors DIR.
SHIPPED_ANCHORS = os.path.normpath(
    os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, os.pardir, "dsp-train", "anchors"))
# Anchor file names the traces record, and the shipped file of the same model.
SHIPPED_ANCHOR_NAMES = {"CustomCartPoleContinuous-v0.json": "CartPoleContinuous-v0.json"}

# Episode plans -------------------------------------------------------------
# Each entry: (driver, seeds, step cap or None for full episodes).
CLASSIC_PLAN = [("anchor", range(5), None), ("random", range(3), None), ("zero", [0], None)]
LANDER_PLAN = CLASSIC_PLAN
WALKER_PLAN = [("anchor", range(3), 200), ("random", [0], 200)]
# Bullet envs: full 1000-step episodes (the swing-up never terminates, so its
# zero-action episode is cut at 200 steps to keep the file small).
SWINGUP_PLAN = [("anchor", range(3), None), ("random", [0], None), ("zero", [0], 200)]
DOUBLE_PENDULUM_PLAN = [("anchor", range(3), None), ("random", [0], None), ("zero", [0], None)]
HOPPER_PLAN = [("anchor", range(3), None), ("random", [0], None), ("zero", [0], None)]
# The seed of the throwaway reset that makes a Bullet env warm (see the docstring).
WARMUP_SEED = 999

# Per-stack environment table.  "key" is the file name / EnvId recorded,
# "make" the id and kwargs given to gym.make, "anchor" the anchor policy file,
# "state" whether env.unwrapped.state exists, "returns" the drivers for which a
# 100-episode returns block is recorded, "bullet" marks the pybullet_envs ones,
# "warm" records on a warm env (see the docstring), "fresh_anchor_episodes"
# adds that many fresh-env anchor episodes (seeds 0, 1, ...) to a warm env's.
ENVS = {
    "gym-0.15.4": [
        dict(key="Pendulum-v0", make=("Pendulum-v0", {}), anchor="Pendulum-v0.json",
             state=True, plan=CLASSIC_PLAN, returns=["anchor"]),
        dict(key="MountainCarContinuous-v0", make=("MountainCarContinuous-v0", {}),
             anchor="MountainCarContinuous-v0.json", state=True, plan=CLASSIC_PLAN,
             returns=["anchor"]),
        dict(key="CartPoleContinuous-v0", make=("CustomCartPoleContinuous-v0", {}),
             anchor="CustomCartPoleContinuous-v0.json", state=True, plan=CLASSIC_PLAN,
             returns=["anchor"]),
        dict(key="LunarLanderContinuous-v2", make=("LunarLanderContinuous-v2", {}),
             anchor="LunarLanderContinuous-v2.json", state=False, plan=LANDER_PLAN,
             returns=["anchor"]),
        dict(key="BipedalWalker-v2", make=("BipedalWalker-v2", {}),
             anchor="BipedalWalker-v2.json", state=False, plan=WALKER_PLAN,
             returns=["anchor", "random"]),
        dict(key="InvertedPendulumSwingupBulletEnv-v0",
             make=("InvertedPendulumSwingupBulletEnv-v0", {}),
             anchor="InvertedPendulumSwingupBulletEnv-v0.json", state=False,
             plan=SWINGUP_PLAN, returns=[], bullet=True),
        dict(key="InvertedDoublePendulumBulletEnv-v0",
             make=("InvertedDoublePendulumBulletEnv-v0", {}),
             anchor="InvertedDoublePendulumBulletEnv-v0.json", state=False,
             plan=DOUBLE_PENDULUM_PLAN, returns=[], bullet=True),
        dict(key="HopperBulletEnv-v0", make=("HopperBulletEnv-v0", {}),
             anchor="HopperBulletEnv-v0.json", state=False, plan=HOPPER_PLAN,
             returns=[], bullet=True, warm=True, fresh_anchor_episodes=1),
    ],
    "gymnasium-1": [
        dict(key="Pendulum-v1", make=("Pendulum-v1", {}), anchor="Pendulum-v0.json",
             state=True, plan=CLASSIC_PLAN, returns=["anchor"]),
        dict(key="MountainCarContinuous-v0", make=("MountainCarContinuous-v0", {}),
             anchor="MountainCarContinuous-v0.json", state=True, plan=CLASSIC_PLAN,
             returns=["anchor"]),
        dict(key="LunarLanderContinuous-v3", make=("LunarLander-v3", {"continuous": True}),
             anchor="LunarLanderContinuous-v2.json", state=False, plan=LANDER_PLAN,
             returns=["anchor"]),
        dict(key="BipedalWalker-v3", make=("BipedalWalker-v3", {}),
             anchor="BipedalWalker-v2.json", state=False, plan=WALKER_PLAN,
             returns=["anchor", "random"]),
    ],
}
RETURNS_EPISODES = 100

# Seeding self-checks: reset values for a few seeds, produced by the real
# environments (docs/seeding.md section 4.3).  (env key, seed) -> state prefix.
SEED_CHECKS = {
    "gym-0.15.4": {
        ("Pendulum-v0", 0): [-2.8000383468574164, 0.9307818744846408],
        ("Pendulum-v0", 1): [1.9313910693392984, 0.029000143971853687],
        ("Pendulum-v0", 42): [-0.7907804774810083, -0.0313228966887249],
        ("Pendulum-v0", 1000000): [-1.5339480624364612, 0.21547252995234523],
        ("MountainCarContinuous-v0", 0): [-0.5891279887498433],
        ("MountainCarContinuous-v0", 1): [-0.4385219128542218],
        ("MountainCarContinuous-v0", 42): [-0.5251713243783344],
    },
    "gymnasium-1": {
        ("Pendulum-v1", 0): [0.8605556614246863, -0.4604265724722594],
        ("Pendulum-v1", 1): [0.07427745862364432, 0.9009273926518706],
        ("Pendulum-v1", 42): [1.721316619099806, -0.12224312049589536],
        ("Pendulum-v1", 1000000): [-0.5612285966394461, -0.5829374809963694],
        ("MountainCarContinuous-v0", 0): [-0.4726076625357092],
        ("MountainCarContinuous-v0", 1): [-0.49763567505994866],
        ("MountainCarContinuous-v0", 42): [-0.44520879028880733],
    },
}


# Stack adapters ------------------------------------------------------------

class OldGymStack:
    """gym 0.15.4: env.seed(k) + reset(); step returns a 4-tuple."""

    name = "gym-0.15.4"

    def __init__(self, dso_cartpole_path):
        import gym
        import Box2D

        if gym.__version__ != "0.15.4":
            sys.exit("--stack gym-0.15.4 needs gym 0.15.4, found %s" % gym.__version__)
        self.gym = gym
        self.versions = {"python": platform.python_version(), "numpy": np.__version__,
                         "gym": gym.__version__, "box2d": Box2D.__version__}
        self.dso_cartpole_path = dso_cartpole_path
        self._cartpole_registered = False

    def _register_cartpole(self):
        if self._cartpole_registered:
            return
        if not self.dso_cartpole_path:
            sys.exit("CartPoleContinuous-v0 needs --dso-cartpole PATH (see the docstring)")
        spec = importlib.util.spec_from_file_location("dso_continuous_cartpole",
                                                      self.dso_cartpole_path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        # Same registration as DSO's dso/task/control/__init__.py.
        self.gym.envs.registration.register(
            id="CustomCartPoleContinuous-v0",
            entry_point=module.CustomCartPoleContinuousEnv,
            max_episode_steps=1000,
            reward_threshold=995.0,
        )
        self._cartpole_registered = True

    def make(self, env_id, kwargs):
        if env_id == "CustomCartPoleContinuous-v0":
            self._register_cartpole()
        if env_id.endswith("BulletEnv-v0"):
            import pybullet_envs  # noqa: F401  (registers the Bullet envs with gym)
        return self.gym.make(env_id, **kwargs)

    def bullet_versions(self):
        import importlib.metadata
        return dict(self.versions, pybullet=importlib.metadata.version("pybullet"))

    @staticmethod
    def reset(env, seed):
        env.seed(seed)
        return env.reset()

    @staticmethod
    def step(env, action):
        obs, reward, done, info = env.step(action)
        truncated = bool(info.get("TimeLimit.truncated", False))
        terminated = bool(done) and not truncated
        return obs, reward, terminated, truncated


class GymnasiumStack:
    """Gymnasium 1.x: reset(seed=k); step returns a 5-tuple."""

    name = "gymnasium-1"

    def __init__(self):
        import gymnasium
        import Box2D

        if not gymnasium.__version__.startswith("1."):
            sys.exit("--stack gymnasium-1 needs gymnasium 1.x, found %s" % gymnasium.__version__)
        self.gym = gymnasium
        self.versions = {"python": platform.python_version(), "numpy": np.__version__,
                         "gymnasium": gymnasium.__version__, "box2d": Box2D.__version__}

    def make(self, env_id, kwargs):
        return self.gym.make(env_id, **kwargs)

    @staticmethod
    def reset(env, seed):
        obs, _info = env.reset(seed=seed)
        return obs

    @staticmethod
    def step(env, action):
        obs, reward, terminated, truncated, _info = env.step(action)
        return obs, reward, bool(terminated), bool(truncated)


# Drivers -------------------------------------------------------------------

class AnchorPolicy:
    """Float64 forward pass of a dsp-anchor-mlp/1 file (see anchors/README.md)."""

    def __init__(self, path):
        with open(path) as f:
            spec = json.load(f)
        if spec.get("format") != "dsp-anchor-mlp/1":
            raise ValueError("%s: not a dsp-anchor-mlp/1 file" % path)
        if spec["obs_normalization"] is not None:
            raise ValueError("%s: observation normalisation not supported here" % path)
        # DSO's TimeFeatureWrapper: the network reads obs ++ [1 - t/max_steps].
        self.time_feature = spec["time_feature"]
        self.max_steps = spec["max_episode_steps"]
        if spec["output"]["squash"] != "tanh":
            raise ValueError("%s: unsupported squash" % path)
        self.obs_dim = spec["obs_dim"]
        self.layers = []
        for layer in spec["layers"]:
            if layer["activation"] not in ("relu", "linear"):
                raise ValueError("%s: unsupported activation" % path)
            b = np.array(layer["bias"], dtype=np.float64)
            if "weight_f32" in layer:
                # Packed by pack_anchor.py: float32 rows, little-endian, base64.
                raw = base64.b64decode(layer["weight_f32"])
                flat = struct.unpack("<%df" % (len(raw) // 4), raw)
                w = np.array(flat, dtype=np.float64).reshape(len(b), -1)
            else:
                w = np.array(layer["weight"], dtype=np.float64)
            self.layers.append((w, b, layer["activation"]))
        self.low = [float(x) for x in spec["output"]["low"]]
        self.high = [float(x) for x in spec["output"]["high"]]

    def __call__(self, obs, t):
        """The action for observation obs, t steps after the reset."""
        h = np.asarray(obs, dtype=np.float64)
        if self.time_feature:
            h = np.concatenate([h, [1.0 - t / self.max_steps]])
        assert h.shape == (self.obs_dim,)
        for w, b, activation in self.layers:
            # Sequential left-to-right sum of the products, then + bias.
            h = np.add.accumulate(w * h, axis=1)[:, -1] + b
            if activation == "relu":
                h = np.maximum(h, 0.0)
        out = []
        for y, lo, hi in zip(h.tolist(), self.low, self.high):
            a = lo + (math.tanh(y) + 1.0) / 2.0 * (hi - lo)
            out.append(min(max(a, lo), hi))
        return np.array(out, dtype=np.float64)


def make_driver(name, seed, env, anchor):
    """Return a function (obs, t) -> float64 action array for one episode."""
    space = env.action_space
    low = np.asarray(space.low, dtype=np.float64)
    high = np.asarray(space.high, dtype=np.float64)
    if name == "anchor":
        if anchor.low != low.tolist() or anchor.high != high.tolist():
            raise ValueError("anchor bounds differ from the env's action space")
        return anchor
    if name == "random":
        rng = np.random.RandomState(RANDOM_DRIVER_SEED_OFFSET + seed)
        return lambda obs, t: rng.uniform(low, high).astype(np.float64)
    if name == "zero":
        return lambda obs, t: np.zeros(space.shape, dtype=np.float64)
    raise ValueError(name)


# Recording -----------------------------------------------------------------

def floats(values):
    """Flat list of exact Python floats (float32 values become their float64 value)."""
    out = [float(x) for x in np.asarray(values).reshape(-1).tolist()]
    for x in out:
        if not math.isfinite(x):
            raise ValueError("non-finite value in trace")
    return out


def find_anchor(name, anchors_dir):
    """The path of anchor file ``name``: in ``anchors_dir`` if given, else shipped."""
    candidates = []
    if anchors_dir:
        candidates.append(os.path.join(anchors_dir, name))
    candidates.append(os.path.join(SHIPPED_ANCHORS, SHIPPED_ANCHOR_NAMES.get(name, name)))
    for path in candidates:
        if os.path.exists(path):
            return path
    sys.exit("anchor %s not found in %s: pass --anchors DIR with a dsp-anchor-mlp/1 file "
             "of that name (see the docstring)" % (name, " or ".join(candidates)))


class Recorder:
    def __init__(self, stack, env_cfg, anchors_dir):
        self.stack = stack
        self.cfg = env_cfg
        self.anchor = AnchorPolicy(find_anchor(env_cfg["anchor"], anchors_dir))
        self.obs_dtypes = set()
        self.history_failures = 0

    def new_env(self, history="fresh"):
        """A new env; "warm": already reset once, with WARMUP_SEED (see the docstring)."""
        env_id, kwargs = self.cfg["make"]
        env = self.stack.make(env_id, kwargs)
        if history == "warm":
            self.stack.reset(env, WARMUP_SEED)
        return env

    def history(self):
        """The env history this env's episodes are recorded with."""
        return "warm" if self.cfg.get("warm") else "fresh"

    def _obs(self, obs):
        self.obs_dtypes.add(np.asarray(obs).dtype.name)
        return floats(obs)

    def initial_state(self, seed):
        env = self.new_env(self.history())
        obs = self.stack.reset(env, seed)
        entry = {"seed": seed, "obs": self._obs(obs)}
        if self.cfg["state"]:
            entry["state"] = floats(np.asarray(env.unwrapped.state, dtype=np.float64))
        env.close()
        return entry

    def run(self, seed, driver_name, max_steps=None, keep=True, history="fresh"):
        """Run one episode on a new env; returns the trace dict (keep=True) or (return, length)."""
        env = self.new_env(history)
        result = self.episode(env, seed, driver_name, max_steps, keep)
        env.close()
        if keep and self.cfg.get("bullet"):
            result = dict(result, env_history=history)
        return result

    def episode(self, env, seed, driver_name, max_steps=None, keep=True):
        """Run one episode on env: env.seed(seed), reset, step until the end."""
        policy = make_driver(driver_name, seed, env, self.anchor)
        obs = self.stack.reset(env, seed)
        actions, observations, rewards, terms, truncs = [], [self._obs(obs)], [], [], []
        total, steps = 0.0, 0
        while True:
            action = policy(obs, steps)
            assert action.dtype == np.float64 and action.shape == env.action_space.shape
            obs, reward, terminated, truncated = self.stack.step(env, action)
            steps += 1
            total += float(reward)
            if keep:
                actions.append(floats(action))
                observations.append(self._obs(obs))
                rewards.append(floats([reward])[0])
                terms.append(terminated)
                truncs.append(truncated)
            if terminated or truncated or (max_steps is not None and steps >= max_steps):
                break
        if not keep:
            return total, steps
        return {"seed": seed, "driver": driver_name, "actions": actions, "obs": observations,
                "rewards": rewards, "terminated": terms, "truncated": truncs}

    def check_history(self, recorded):
        """A Bullet episode must not depend on the episodes before it (see the docstring).

        Re-runs the recorded anchor episode after another warm-up (a reset with
        another seed and 50 random steps); for an env recorded fresh, also on a
        warm env.
        """
        seed = recorded["seed"]
        env = self.new_env()
        self.stack.reset(env, seed + 1)
        rng = np.random.RandomState(RANDOM_DRIVER_SEED_OFFSET + seed)
        low, high = env.action_space.low, env.action_space.high
        for _ in range(50):
            _, _, terminated, truncated = self.stack.step(env, rng.uniform(low, high))
            if terminated or truncated:
                self.stack.reset(env, seed + 2)
        checks = [("after another warm-up", self.episode(env, seed, "anchor"))]
        env.close()
        if self.history() == "fresh":
            warm = self.run(seed, "anchor", history="warm")
            checks.append(("on a warm env", warm))
        same = lambda a, b: all(a[k] == b[k] for k in ("actions", "obs", "rewards", "terminated", "truncated"))
        for name, other in checks:
            ok = same(recorded, other)
            self.history_failures += not ok
            print("  history check %-36s seed %d %s: same episode %s" % (
                self.cfg["key"], seed, "ok  " if ok else "FAIL", name))

    def record(self):
        cfg = self.cfg
        history = self.history()
        initial = [self.initial_state(k) for k in INITIAL_STATE_SEEDS]
        episodes = []
        for driver, seeds, cap in cfg["plan"]:
            for seed in seeds:
                episodes.append(self.run(seed, driver, max_steps=cap, history=history))
        for seed in range(cfg.get("fresh_anchor_episodes", 0)):
            episodes.append(self.run(seed, "anchor", history="fresh"))
        if cfg.get("bullet"):
            self.check_history(episodes[0])
        returns = []
        for driver in cfg["returns"]:
            rets, lens = [], []
            for seed in range(RETURNS_EPISODES):
                r, n = self.run(seed, driver, keep=False)
                rets.append(r)
                lens.append(n)
            returns.append({"driver": driver, "first_seed": 0, "episodes": RETURNS_EPISODES,
                            "returns": rets, "lengths": lens})
        if len(self.obs_dtypes) != 1:
            raise ValueError("mixed observation dtypes: %s" % sorted(self.obs_dtypes))
        env_id, kwargs = cfg["make"]
        doc = {
            "format": FORMAT,
            "env": cfg["key"],
            "stack": self.stack.name,
            "make": {"id": env_id, "kwargs": kwargs},
            "versions": self.stack.bullet_versions() if cfg.get("bullet") else self.stack.versions,
            "obs_dtype": self.obs_dtypes.pop(),
            "action_dtype": "float64",
            "anchor": cfg["anchor"],
            "initial_states": initial,
            "episodes": episodes,
        }
        if returns:
            doc["returns"] = returns
        return doc


# Checks and summary ----------------------------------------------------------

def seed_checks(stack_name, docs):
    failures = 0
    for (key, seed), expected in sorted(SEED_CHECKS[stack_name].items()):
        if key not in docs:
            continue
        entry = next(e for e in docs[key]["initial_states"] if e["seed"] == seed)
        got = entry["state"][:len(expected)]
        ok = got == expected
        failures += not ok
        print("  seed check %-26s seed %-7d %s %s" % (key, seed, "ok  " if ok else "FAIL", got))
    return failures


def mean_std(xs):
    m = sum(xs) / len(xs)
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))


def summarize(path, doc):
    eps = doc["episodes"]
    print("%s: %d bytes, obs %s, %d episodes, %d steps" % (
        path, os.path.getsize(path), doc["obs_dtype"], len(eps),
        sum(len(e["actions"]) for e in eps)))
    for e in eps:
        end = ("terminated" if e["terminated"][-1] else
               "truncated" if e["truncated"][-1] else "cut")
        print("  %-6s seed %d: %4d steps, return %10.4f, %s, last reward %r%s" % (
            e["driver"], e["seed"], len(e["actions"]), sum(e["rewards"]), end, e["rewards"][-1],
            ", %s env" % e["env_history"] if "env_history" in e else ""))
    for block in doc.get("returns", []):
        m, s = mean_std(block["returns"])
        lm, _ = mean_std(block["lengths"])
        print("  returns %-6s seeds %d..%d: mean %.2f +- %.2f, mean length %.1f" % (
            block["driver"], block["first_seed"], block["first_seed"] + block["episodes"] - 1,
            m, s, lm))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--stack", required=True, choices=sorted(ENVS))
    parser.add_argument("--dso-cartpole", metavar="PATH",
                        help="path to DSO's continuous_cartpole.py (gym-0.15.4 stack)")
    parser.add_argument("--anchors", metavar="DIR",
                        help="anchor files searched before the shipped ones (dsp-train/anchors)")
    parser.add_argument("--out", metavar="DIR",
                        default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                             os.pardir, "tests", "traces"))
    parser.add_argument("--only", action="append", metavar="ENVID",
                        help="record only this env (repeatable)")
    args = parser.parse_args()

    if args.stack == "gym-0.15.4":
        stack = OldGymStack(args.dso_cartpole)
    else:
        stack = GymnasiumStack()

    env_cfgs = ENVS[args.stack]
    if args.only:
        unknown = set(args.only) - {c["key"] for c in env_cfgs}
        if unknown:
            sys.exit("unknown env(s) for this stack: %s" % ", ".join(sorted(unknown)))
        env_cfgs = [c for c in env_cfgs if c["key"] in args.only]

    out_dir = os.path.normpath(os.path.join(args.out, args.stack))
    os.makedirs(out_dir, exist_ok=True)
    docs = {}
    history_failures = 0
    for cfg in env_cfgs:
        recorder = Recorder(stack, cfg, args.anchors)
        doc = recorder.record()
        history_failures += recorder.history_failures
        path = os.path.join(out_dir, cfg["key"] + ".json")
        text = json.dumps(doc, separators=(",", ":"), allow_nan=False)
        with open(path, "w", encoding="ascii", newline="\n") as f:
            f.write(text)
            f.write("\n")
        docs[cfg["key"]] = doc
        summarize(path, doc)
        sys.stdout.flush()

    failures = seed_checks(args.stack, docs)
    if failures:
        sys.exit("%d seeding self-check(s) failed" % failures)
    if history_failures:
        sys.exit("%d env-history self-check(s) failed" % history_failures)


if __name__ == "__main__":
    main()
