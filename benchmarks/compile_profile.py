"""What numba compiles during a test run (or any pytest selection), kernel by kernel.

A pytest plugin and its report. The plugin listens to numba's ``numba:compile`` events and
writes, per pytest process (each pytest-xdist worker its own file), one row per compilation:
the kernel, its signature, the CPU seconds spent compiling it (the compiling thread's, so a
busy machine does not inflate them; exclusive of the kernels it compiled inside, and
inclusive), and the test that triggered it. The report sums the rows by
kernel and by test file and lists the kernels compiled more than once, by signature, which is
where a fresh suite's time goes (one kernel typed two ways compiles twice)::

    find src -name '*.nbi' -delete -o -name '*.nbc' -delete       # an empty kernel cache
    SHOAL_COMPILE_PROFILE=/tmp/cprof PYTHONPATH=src:benchmarks python -m pytest -p compile_profile
    python benchmarks/compile_profile.py /tmp/cprof

A warm cache compiles nothing, so the report is empty there: empty the cache first.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import time
from pathlib import Path

_rows: list[list] = []
_test = ["(collection)"]
_stack: list[list[float]] = []


def _listen() -> None:
    from numba.core import event

    class _Compiles(event.Listener):
        def on_start(self, ev) -> None:
            _stack.append([time.thread_time(), 0.0])

        def on_end(self, ev) -> None:
            start, inner = _stack.pop()
            took = time.thread_time() - start
            if _stack:
                _stack[-1][1] += took
            fn = getattr(ev.data["dispatcher"], "py_func", None)
            _rows.append([
                getattr(fn, "__module__", "?"), getattr(fn, "__qualname__", "?"),
                str(ev.data["args"]), took - inner, took, _test[0],
            ])  # fmt: skip

    event.register("numba:compile", _Compiles())


def pytest_configure(config) -> None:
    if os.environ.get("SHOAL_COMPILE_PROFILE"):
        _listen()


def pytest_runtest_setup(item) -> None:
    _test[0] = item.nodeid


def pytest_sessionfinish(session) -> None:
    out = os.environ.get("SHOAL_COMPILE_PROFILE")
    if not out:
        return
    Path(out).mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    (Path(out) / f"compiles_{worker}.json").write_text(json.dumps(_rows))


def report(folder: Path, top: int) -> None:
    rows = []
    for path in sorted(folder.glob("compiles_*.json")):
        worker = path.stem.removeprefix("compiles_")
        rows += [[worker, *r] for r in json.loads(path.read_text())]
    if not rows:
        raise SystemExit(f"no compilation recorded in {folder} (was the kernel cache empty?)")
    total = sum(r[4] for r in rows)
    print(f"{len(rows)} compilations, {total:.1f} CPU s compiling (exclusive, all processes)")
    kernels: dict = collections.defaultdict(lambda: [0.0, 0, set()])
    files: dict = collections.defaultdict(float)
    same: dict = collections.defaultdict(list)
    for worker, module, name, sig, exclusive, _, test in rows:
        k = kernels[module, name]
        k[0] += exclusive
        k[1] += 1
        k[2].add(sig)
        files[test.split("::")[0]] += exclusive
        same[module, name, sig].append(worker)
    print(f"\n{'s':>8} {'times':>5} {'types':>5}  kernel")
    for (module, name), (s, n, sigs) in sorted(kernels.items(), key=lambda x: -x[1][0])[:top]:
        print(f"{s:8.1f} {n:5d} {len(sigs):5d}  {module}.{name}")
    print(f"\n{'s':>8}  test file (the compilations its tests triggered)")
    for f, s in sorted(files.items(), key=lambda x: -x[1])[:top]:
        print(f"{s:8.1f}  {f}")
    # numba's own overloads (np.empty, min, ...) are compiled inside each kernel: left out
    same = {k: w for k, w in same.items() if not k[0].startswith("numba.")}
    kernels = {k: v for k, v in kernels.items() if not k[0].startswith("numba.")}
    twice = {k: w for k, w in same.items() if len(w) > 1}
    print(f"\nsignatures compiled more than once: {len(twice)} of {len(same)}", end="")
    print(" (in one process: a cache miss; in two: workers compiling side by side)")
    for (module, name, _), workers in sorted(twice.items(), key=lambda x: -len(x[1]))[:top]:
        print(f"  {module}.{name}: {', '.join(workers)}")
    several = {k: v for k, v in kernels.items() if len(v[2]) > 1}
    print(f"\nkernels compiled for several signatures: {len(several)}")
    for (module, name), (s, _, sigs) in sorted(several.items(), key=lambda x: -x[1][0])[:top]:
        print(f"  {module}.{name}: {len(sigs)} signatures, {s:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path, help="the SHOAL_COMPILE_PROFILE folder of a run")
    ap.add_argument("--top", type=int, default=25, help="rows per table")
    args = ap.parse_args()
    report(args.folder, args.top)


if __name__ == "__main__":
    main()
