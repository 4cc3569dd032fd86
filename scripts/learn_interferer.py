"""Learn an interferer policy with CMA-ES on the vectorised environment (no RL framework).

The policy is linear: ``action = tanh(W f + b)`` with ``f`` the observation of
:class:`shoal.studies.envs.InterfererVectorEnv` scaled (positions / 10 m, velocities / 2 m/s). Each
generation, every one of the ``popsize`` candidates flies ``episodes`` episodes, all of them
replicas of one simulation (``popsize x episodes`` replicas stepped together); a candidate's
fitness is its mean return (the drop of its closest approach to any UAV, m). The learning
curve (the population's mean and best fitness per generation, and the return of flying
straight at the nearest UAV for reference) goes to ``OUT/learning-curve.png``, the best
policy to ``OUT/policy.npz``, the numbers to ``OUT/curve.csv``.

    python scripts/learn_interferer.py [--generations 15] [--popsize 8] [--episodes 8]
                                       [--duration 30] [--out learn-interferer]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def rollout(env, weights: np.ndarray, seed: int) -> np.ndarray:
    """Each replica's return with its policy's weights (R, 2, F + 1)."""
    obs, _ = env.reset(seed=seed)
    total = np.zeros(env.num_envs)
    scale = np.ones(obs.shape[1])
    scale[:-3] = np.tile([10, 10, 10, 2, 2, 2, 1], obs.shape[1] // 7)
    scale[-3:] = 2.0
    while True:
        f = np.concatenate([obs / scale, np.ones((env.num_envs, 1))], axis=1)
        act = np.tanh(np.einsum("raf,rf->ra", weights, f))
        obs, reward, term, trunc, _ = env.step(act.astype(np.float32))
        total += reward
        if np.all(term | trunc):
            return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=15)
    ap.add_argument("--popsize", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=Path("learn-interferer"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    import cma

    from shoal.jit import set_threads
    from shoal.studies.envs import InterfererVectorEnv

    set_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    over = ["radio.drop_probability=0.2", f"duration={args.duration}"]
    pop, eps = args.popsize, args.episodes
    env = InterfererVectorEnv(pop * eps, "evasion", over, k_nearest=3)
    feats = env.single_observation_space.shape[0] + 1
    dims = env.single_action_space.shape[0]
    # reference: straight at the nearest UAV (the first observed row), the same seeds
    chase = np.zeros((pop * eps, dims, feats))
    chase[:, 0, 0] = chase[:, 1, 1] = 20.0
    rng = np.random.default_rng(args.seed)
    es = cma.CMAEvolutionStrategy(np.zeros(dims * feats), 0.5,
                                  {"popsize": pop, "seed": args.seed + 1, "verbose": -9})
    rows, best, best_w = [], -np.inf, None
    start = time.perf_counter()
    for gen in range(args.generations):
        seed = int(rng.integers(0, 2**31 - 1))
        xs = es.ask()
        w = np.repeat(np.array(xs).reshape(pop, dims, feats), eps, axis=0)
        ret = rollout(env, w, seed).reshape(pop, eps).mean(axis=1)
        ref = float(rollout(env, chase, seed).mean())
        es.tell(xs, list(-ret))
        if ret.max() > best:
            best, best_w = float(ret.max()), np.array(xs[int(ret.argmax())])
        rows.append((gen, float(ret.mean()), float(ret.max()), ref))
        print(f"generation {gen}: mean return {ret.mean():.3f} m, best {ret.max():.3f} m, "
              f"chase-nearest {ref:.3f} m ({time.perf_counter() - start:.0f} s)", flush=True)
    np.savez(args.out / "policy.npz", weights=best_w.reshape(dims, feats))
    (args.out / "curve.csv").write_text(
        "generation,mean_return,best_return,chase_nearest_return\n"
        + "".join(f"{g},{m:.6g},{b:.6g},{c:.6g}\n" for g, m, b, c in rows)
    )
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g, m, b, c = (np.array(x) for x in zip(*rows, strict=True))
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(g, m, "o-", label="population mean")
    ax.plot(g, b, "s-", label="best candidate")
    ax.plot(g, c, "k--", label="fly at the nearest UAV (reference)")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("generation")
    ax.set_ylabel("return: drop of the closest approach [m]")
    ax.set_title(f"CMA-ES on InterfererVectorEnv ({pop} x {eps} replicas, evasion)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "learning-curve.png", dpi=120)
    print(f"learning curve: {args.out / 'learning-curve.png'}")


if __name__ == "__main__":
    main()
