"""Which action dimension of an anchored search is easiest to make symbolic?

For each action dimension of a multi-action Gymnasium environment (or those --dims names), this
records episodes of the shipped anchor, fits that dimension's action by least squares on the
observations (all of them, then the best 1 to --max-inputs chosen greedily), and runs each fit
in closed loop: that dimension from the fit, clipped to the bounds, the others from the anchor.
A dimension whose sparse fit keeps the anchor's return is a good first round (docs/anchoring.md,
"BipedalWalker-v2: which dimension first"). Each fit runs at each gain --gains lists (default
1), its output scaled before the clip: an anchor that sits at its bounds acts like a saturated
law, which a fit to its actions underestimates. --episodes sets both the anchor episodes the
fits are made on and the closed-loop episodes they are scored on.

    python dsp-train/scripts/anchor_dimensions.py --env BipedalWalker-v3 \
        --anchor dsp-train/anchors/BipedalWalker-v2.json
    python dsp-train/scripts/anchor_dimensions.py --anchor dsp-train/anchors/BipedalWalker-v2.json \
        --dims 1 --gains 1,3,100

Needs numpy and gymnasium[box2d]. Each episode runs in a fresh environment (docs/environments.md).
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, os.pardir, "dsp-envs",
                                "scripts"))
from record_traces import AnchorPolicy  # noqa: E402


def episode(env_id, anchor, seed, dim=None, fit=None, record=None):
    """One episode from seed: the anchor acting, dimension dim replaced by fit(obs) if given;
    appends (observation, anchor's action in every dimension) to record. Returns the return."""
    import gymnasium

    env = gymnasium.make(env_id)
    low, high = env.action_space.low, env.action_space.high
    obs, _ = env.reset(seed=seed)
    total, t = 0.0, 0
    while True:
        action = np.clip(anchor(obs, t), low, high)
        if record is not None:
            record.append((np.array(obs, dtype=np.float64), action.copy()))
        if fit is not None:
            action[dim] = np.clip(fit(obs), low[dim], high[dim])
        obs, reward, terminated, truncated, _ = env.step(action)
        total += reward
        t += 1
        if terminated or truncated:
            env.close()
            return total


def least_squares(x, y, columns):
    """Least-squares weights of y on the given columns of x, then an offset."""
    a = np.hstack([x[:, columns], np.ones((len(y), 1))])
    w, *_ = np.linalg.lstsq(a, y, rcond=None)
    return w


def comma_list(kind):
    """An argparse type: a comma-separated list of finite values of kind, without repeats, or a
    usage error naming the bad item."""
    def parse(text):
        values = []
        for item in text.split(","):
            try:
                value = kind(item)
            except ValueError:
                value = None
            if value is None or not np.isfinite(value):
                raise argparse.ArgumentTypeError("%r in %r is not %s" % (
                    item, text, "a whole number" if kind is int else "a finite number"))
            if value in values:
                raise argparse.ArgumentTypeError("%r in %r is given twice" % (item, text))
            values.append(value)
        return values
    return parse


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="BipedalWalker-v3")
    parser.add_argument("--anchor", required=True, help="a dsp-anchor-mlp/1 file")
    parser.add_argument("--episodes", type=int, default=10, help="anchor episodes recorded, and closed-loop episodes")
    parser.add_argument("--max-inputs", type=int, default=6, help="largest sparse fit")
    parser.add_argument("--dims", type=comma_list(int), default=None,
                        help="action dimensions to fit, 1-based, e.g. 1,3 (default: all)")
    parser.add_argument("--gains", type=comma_list(float), default=[1.0],
                        help="factors the fit's output is scaled by before the clip, e.g. 1,3,100")
    args = parser.parse_args()
    gains = args.gains
    anchor = AnchorPolicy(args.anchor)
    dims = range(len(anchor.low)) if args.dims is None else [d - 1 for d in args.dims]
    for dim in dims:
        if not 0 <= dim < len(anchor.low):
            parser.error("--dims: %d is not between 1 and %d, the anchor's action dimensions" % (
                dim + 1, len(anchor.low)))
    record = []
    returns = [episode(args.env, anchor, 3_000_000 + i, record=record) for i in range(args.episodes)]
    x = np.array([o for o, _ in record])
    actions = np.array([a for _, a in record])
    print("%s: anchor %.1f over %d episodes, %d samples" % (args.env, np.mean(returns), len(returns), len(x)))

    def closed_loop(dim, fit):
        """Closed-loop mean return of the fit at each gain, as text."""
        means = [np.mean([episode(args.env, anchor, 1_000_000 + i, dim, lambda o, g=g: g * fit(o))
                          for i in range(args.episodes)]) for g in gains]
        if len(gains) == 1 and gains[0] == 1:
            return "%.1f" % means[0]
        return ", ".join("x%g: %.1f" % (g, m) for g, m in zip(gains, means))

    for dim in dims:
        y = actions[:, dim]
        lo, hi = anchor.low[dim], anchor.high[dim]
        std = y.std() if y.std() > 0 else 1.0

        def nrmse(columns, w):
            pred = np.clip(np.hstack([x[:, columns], np.ones((len(y), 1))]) @ w, lo, hi)
            return np.sqrt(np.mean((pred - y) ** 2)) / std

        every = list(range(x.shape[1]))
        w = least_squares(x, y, every)
        print("a%d: at a bound %.0f%% of steps; linear fit NRMSE %.3f, closed loop %s" % (
            dim + 1, 100 * np.mean(np.abs(y - (lo + hi) / 2) > 0.99 * (hi - lo) / 2), nrmse(every, w),
            closed_loop(dim, lambda o, w=w: np.append(o, 1.0) @ w)))
        chosen = []
        for _ in range(min(args.max_inputs, x.shape[1])):
            best = min(((nrmse(chosen + [j], least_squares(x, y, chosen + [j])), j)
                        for j in every if j not in chosen))
            chosen.append(best[1])
            w = least_squares(x, y, chosen)
            terms = " ".join("%+.2f*s%d" % (c, k + 1) for c, k in zip(w[:-1], chosen))
            print("    %d inputs: %s %+.2f  NRMSE %.3f, closed loop %s" % (
                len(chosen), terms, w[-1], best[0],
                closed_loop(dim, lambda o, w=w, c=list(chosen): np.append(np.asarray(o)[c], 1.0) @ w)))


if __name__ == "__main__":
    main()
