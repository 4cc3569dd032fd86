"""Steps per second of the learning environments: the vectorised interferer environment
(R replicas of one shoal.sim.simulate.Simulation) against a loop of R single environments.

Both step the same R episodes (``evasion``, 3 UAVs with the UVDAR sensor model, 20 % message
loss; the same episode seeds; the learner flies a fixed random action per replica), one
process, one compute thread. The single environments are stepped for fewer steps (their cost
per step does not depend on the step), and the rate is replica-steps per wall second. The
benchmark also checks that the two give the same observations.

    python benchmarks/envs.py [--replicas 256] [--steps 100] [--loop-steps 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--replicas", type=int, default=256)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--loop-steps", type=int, default=10)
    args = ap.parse_args()
    from shoal.jit import set_threads
    from shoal.studies.envs import InterfererEnv, InterfererVectorEnv

    set_threads(1)
    over = ["radio.drop_probability=0.2"]
    r = args.replicas
    acts = np.random.default_rng(0).uniform(-1, 1, (r, 2)).astype(np.float32)
    vec = InterfererVectorEnv(r, "evasion", over)
    vec.reset(seed=0)  # warm-up: compiles the kernels, first steps
    vec.step(acts)
    t0 = time.perf_counter()
    _, info = vec.reset(seed=1)
    t_reset = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(args.steps):
        obs_v, *_ = vec.step(acts)
    t_vec = time.perf_counter() - t0
    singles = [InterfererEnv("evasion", over) for _ in range(r)]
    t0 = time.perf_counter()
    for k, env in enumerate(singles):
        env.reset(options={"scenario_seed": int(info["seed"][k])})
    t_reset_loop = time.perf_counter() - t0
    t0 = time.perf_counter()
    last = []
    for _ in range(args.loop_steps):
        last = [env.step(acts[k])[0] for k, env in enumerate(singles)]
    t_loop = time.perf_counter() - t0
    # the same episodes: replay the vector env for loop-steps and compare
    vec.reset(seed=1)
    for _ in range(args.loop_steps):
        obs_v, *_ = vec.step(acts)
    same = bool(np.array_equal(obs_v, np.stack(last)))
    rate_v = r * args.steps / t_vec
    rate_l = r * args.loop_steps / t_loop
    print(f"replicas {r}, 3 UAVs (evasion, UVDAR, 20 % loss), one thread")
    print(f"vector env (ensemble): {rate_v:10.0f} replica-steps/s "
          f"({args.steps} steps in {t_vec:.2f} s; reset {t_reset:.2f} s)")
    print(f"loop of single envs:   {rate_l:10.0f} replica-steps/s "
          f"({args.loop_steps} steps in {t_loop:.2f} s; reset {t_reset_loop:.2f} s)")
    print(f"speed-up {rate_v / rate_l:.1f}x; same observations: {same}")


if __name__ == "__main__":
    main()
