"""Where the CPU time of a study goes: single runs against one ensemble, per agent-step.

Runs ``--sample`` seeds of a scenario one after the other (one :class:`Simulation` each, its
settle phase included) and then ``--replicas`` seeds as one ensemble, with a CPU clock
(``time.process_time_ns``) around every call of a compiled kernel from Python (kernels called
by other kernels count in their caller), metrics only. Prints, for each kernel, nanoseconds of
CPU per agent-step (one agent, one control step, settle steps included) in the single runs and
in the ensemble and its calls per control step of one simulation; then the time outside the
kernels (Python, numpy and the clocks themselves, about a microsecond a call). A kernel whose
cost per agent-step is higher in the ensemble than in the single runs makes the ensemble pay
more for the same work; what grouping cannot save is the cost per agent-step both pay.

Usage::

    python benchmarks/replica_kernels.py shock50 --replicas 64 --sample 4
    python benchmarks/replica_kernels.py open-flock --replicas 16 --sample 2 \\
        --set swarm.n=1000 --set duration=4

One compute thread. Numbers depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
import time
from typing import Any


class _Clocked:
    """A compiled kernel with a CPU clock around each call from Python, adding to
    ``spent[label]`` and ``calls[label]``; every other attribute is the kernel's (a kernel
    loaded later reads its typing)."""

    def __init__(self, kernel: Any, label: str, spent: dict, calls: collections.Counter):
        self.kernel, self.label, self.spent, self.calls = kernel, label, spent, calls

    def __getattr__(self, name: str) -> Any:
        return getattr(self.kernel, name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        start = time.process_time_ns()
        try:
            return self.kernel(*args, **kwargs)
        finally:
            self.spent[self.label] += time.process_time_ns() - start
            self.calls[self.label] += 1


def clock_kernels(spent: dict, calls: collections.Counter) -> None:
    """Every compiled kernel of a loaded shoal module that no kernel calls (those count in
    their caller; one compiled later would resolve its callee as the clock and fail to type),
    clocked by its name into ``spent`` (ns of CPU) and ``calls``, for the rest of the process."""
    from numba.core.registry import CPUDispatcher

    import shoal.jit

    found = [
        (module, attr, value)
        for name, module in list(sys.modules.items()) if name.startswith("shoal")
        for attr, value in list(vars(module).items())
        if isinstance(value, CPUDispatcher | shoal.jit._Dual)
    ]  # fmt: skip
    called = {name for *_, value in found for name in value.py_func.__code__.co_names}
    clocks: dict[int, _Clocked] = {}
    for module, attr, value in found:
        if attr not in called:
            label = getattr(value, "__name__", attr)
            clock = clocks.setdefault(id(value), _Clocked(value, label, spent, calls))
            setattr(module, attr, clock)


def _measure(
    scenarios: list, together: bool, spent: dict, calls: collections.Counter
) -> tuple[int, dict, collections.Counter, int]:
    """CPU ns of the whole runs, each kernel's CPU ns and calls (from the clocks of
    :func:`clock_kernels`, writing to ``spent`` and ``calls``), and the simulation steps
    (control steps times simulations)."""
    from shoal.sim.simulate import Simulation

    spent.clear()
    calls.clear()
    groups = [scenarios] if together else [[s] for s in scenarios]
    start = time.process_time_ns()
    for group in groups:
        sim = Simulation(group if together else group[0], events=False)
        for _ in range(round(sim.scenario.duration / sim.dt)):
            sim.step()
    total = time.process_time_ns() - start
    dt = scenarios[0].timing.control_dt
    steps = round(scenarios[0].swarm.settle / dt) + round(scenarios[0].duration / dt)
    return total, dict(spent), collections.Counter(calls), steps * len(groups)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="shock50")
    ap.add_argument("--replicas", type=int, default=64, help="seeds in the ensemble")
    ap.add_argument("--sample", type=int, default=4, help="seeds run one after the other")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--most", type=int, default=20, help="kernels listed")
    args = ap.parse_args()

    from shoal.jit import set_threads
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import Simulation

    set_threads(1)
    scenarios = [
        load_scenario(args.scenario, [f"seed={k}", *args.set]) for k in range(args.replicas)
    ]
    warm = scenarios[0].model_copy(update={"duration": 1.0})
    for group in ([warm], [warm, warm.model_copy(update={"seed": 1})]):
        sim = Simulation(group if len(group) > 1 else group[0], events=False)
        for _ in range(10):
            sim.step()
    n = scenarios[0].swarm.n
    spent: dict[str, float] = collections.defaultdict(float)
    calls: collections.Counter = collections.Counter()
    clock_kernels(spent, calls)
    single = _measure(scenarios[: args.sample], False, spent, calls)
    ensemble = _measure(scenarios, True, spent, calls)
    per = [1.0 / (single[3] * n), 1.0 / (ensemble[3] * n * args.replicas)]
    print(
        f"{' '.join([args.scenario, *args.set])}: N = {n}, {args.sample} single runs against "
        f"an ensemble of {args.replicas}; CPU ns per agent-step (settle steps included), "
        "calls per step of a simulation"
    )
    print(f"  {'':34s} {'single':>9s} {'ensemble':>9s} {'ratio':>6s} {'calls':>6s} {'calls':>6s}")

    def row(label: str, a: float, b: float, ca: float = math.nan, cb: float = math.nan) -> None:
        ratio = a / b if b else math.inf
        print(f"  {label:34s} {a:9.1f} {b:9.1f} {ratio:6.2f} {ca:6.2f} {cb:6.2f}")

    (t1, k1, c1, s1), (t2, k2, c2, s2) = single, ensemble
    row("whole run", t1 * per[0], t2 * per[1])
    in1, in2 = sum(k1.values()), sum(k2.values())
    row("  inside compiled kernels", in1 * per[0], in2 * per[1])
    row("  outside (Python, numpy)", (t1 - in1) * per[0], (t2 - in2) * per[1])
    names = sorted(set(k1) | set(k2), key=lambda k: -max(k1.get(k, 0.0), k2.get(k, 0.0)))
    for name in names[: args.most]:
        row(
            f"    {name}", k1.get(name, 0.0) * per[0], k2.get(name, 0.0) * per[1],
            c1[name] / s1, c2[name] / s2,
        )  # fmt: skip


if __name__ == "__main__":
    main()
