"""The threading configuration shoal sets before numba starts (shoal.jit)."""

import json
import os
import subprocess
import sys

import numba
import numpy as np
import pytest

import shoal.jit as jit_config

_PROBE = (
    "import json, os, numba, shoal.jit as j; "
    "print(json.dumps({'policy': os.environ.get('OMP_WAIT_POLICY'), 'auto': j.auto_threads(), "
    "'threads': j.threads(), 'layer': str(numba.config.THREADING_LAYER)}))"
)


def _probe(**env: str) -> dict:
    base = {
        k: v
        for k, v in os.environ.items()
        if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "NUMBA_THREADING_LAYER")
    }
    out = subprocess.run([sys.executable, "-c", _PROBE], env={**base, **env}, check=True,
                         capture_output=True, text=True).stdout  # fmt: skip
    return json.loads(out.strip().splitlines()[-1])


def test_idle_openmp_threads_sleep_unless_the_user_chose_a_policy():
    assert jit_config.configure_threading({}) == {"OMP_WAIT_POLICY": "PASSIVE"}
    env = {"OMP_WAIT_POLICY": "active"}
    assert jit_config.configure_threading(env) == {} and env == {"OMP_WAIT_POLICY": "active"}
    env = {"GOMP_SPINCOUNT": "1000"}
    assert jit_config.configure_threading(env) == {} and "OMP_WAIT_POLICY" not in env
    assert _probe()["policy"] == "PASSIVE"
    assert _probe(OMP_WAIT_POLICY="ACTIVE")["policy"] == "ACTIVE"


def test_auto_is_every_core_on_a_sleeping_layer_and_keeps_the_users_settings():
    if not any(jit_config._layer_loads(layer) for layer in ("tbb", "omp")):
        pytest.skip("neither libtbb nor libgomp loads here: auto is one thread")
    top = int(numba.config.NUMBA_NUM_THREADS)
    assert jit_config.auto_threads() == top
    one = _probe(NUMBA_NUM_THREADS="1")
    assert one["auto"] == one["threads"] == 1
    named = _probe(NUMBA_THREADING_LAYER="workqueue")
    assert named["layer"] == "workqueue" and named["auto"] == top  # the user's choice stands


def test_only_workqueue_available_means_one_thread(monkeypatch):
    monkeypatch.delenv("NUMBA_THREADING_LAYER", raising=False)
    monkeypatch.setattr(numba.config, "THREADING_LAYER", "default")
    monkeypatch.setattr(jit_config, "_layer_loads", lambda layer: False)
    assert jit_config.auto_threads() == 1


def test_set_threads_auto_and_its_errors():
    before = jit_config.threads()
    try:
        jit_config.set_threads(1)
        assert jit_config.threads() == 1 and not jit_config.parallel_for(10**6)
        jit_config.set_threads("auto")
        assert jit_config.threads() == jit_config.auto_threads()
    finally:
        jit_config.set_threads(before)
    top = int(numba.config.NUMBA_NUM_THREADS)
    for bad in ("many", 0, top + 1, True, 1.5):
        with pytest.raises(ValueError, match=f"must be auto or an integer from 1 to {top}"):
            jit_config.set_threads(bad)


def _kernel_module(path, name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_load_cached_loads_what_an_earlier_run_compiled_and_compiles_nothing(tmp_path):
    src = tmp_path / "kern.py"
    src.write_text("from shoal.jit import jit\n\n\n@jit\ndef plus_one(x):\n    return x + 1\n")
    first = _kernel_module(src, "kern_first")
    assert jit_config.load_cached(first.plus_one, 1) is False  # nothing cached: nothing done
    assert first.plus_one.signatures == [] and not first.plus_one.stats.cache_misses
    assert first.plus_one(1) == 2  # the first call compiles it and writes the cache
    assert sum(first.plus_one.stats.cache_misses.values()) == 1
    again = _kernel_module(src, "kern_again")  # a new process would see the same files
    assert jit_config.load_cached(again.plus_one, 1) is True
    assert len(again.plus_one.signatures) == 1 and not again.plus_one.stats.cache_misses
    assert jit_config.load_cached(again.plus_one, 1.5) is False  # another type: not compiled
    assert again.plus_one(41) == 42 and not again.plus_one.stats.cache_misses


def test_load_cached_reads_a_cached_kernel_once(tmp_path, monkeypatch):
    """A load is one read of numba's cache (milliseconds each), registered as numba's own
    load registers it (a cache hit); a kernel already loaded is not read again."""
    src = tmp_path / "kern_once.py"
    src.write_text("from shoal.jit import jit\n\n\n@jit\ndef twice(x):\n    return 2 * x\n")
    assert _kernel_module(src, "kern_once_first").twice(2) == 4  # compiled and cached
    again = _kernel_module(src, "kern_once_again")
    cache, reads = again.twice._cache, []
    read = cache.load_overload
    monkeypatch.setattr(cache, "load_overload", lambda *a: reads.append(a) or read(*a))
    assert jit_config.load_cached(again.twice, 3) is True
    assert len(reads) == 1 and sum(again.twice.stats.cache_hits.values()) == 1
    assert jit_config.load_cached(again.twice, 4) is True and len(reads) == 1
    assert again.twice(21) == 42 and len(reads) == 1 and not again.twice.stats.cache_misses


def test_load_cached_loads_a_star_argument_kernel_as_its_calls_type_it(tmp_path):
    """numba types ``f(*args)`` as one tuple argument: load_cached finds such a kernel's cached
    machine code (the protocol's quiet kernels are of this kind)."""
    src = tmp_path / "kern_star.py"
    src.write_text(
        "from shoal.jit import jit\n\n\n@jit\ndef total(*args):\n    return args[0] + args[1]\n"
    )
    first = _kernel_module(src, "kern_star_first")
    assert first.total(1.0, 2) == 3.0
    again = _kernel_module(src, "kern_star_again")
    assert jit_config.load_cached(again.total, 1.0, 2) is True
    assert len(again.total.signatures) == 1 and not again.total.stats.cache_misses
    assert again.total(3.0, 4) == 7.0 and not again.total.stats.cache_misses
    assert jit_config.load_cached(again.total, 1.0, 2.0) is False  # other types: not cached


_SIMPLIFY = """from shoal.jit import jit


@jit(inline="always")
def _put(out, w, v):
    out[w] = v
    return w + 1


@jit(inline="always")
def _step(k, x, y, out, seen, w):
    if x[k] > 0.9:
        return w, -1.0
    seen[0] += 1
    for j in range(3):
        if y[(k + j) % y.size] > 0.5:
            w = _put(out, w, x[k])
    return w, y[k]


@jit
def plain(x, y, out, seen):
    total, w = 0.0, 0
    for k in range(x.size):
        w, v = _step(k, x, y, out, seen, w)
        total += v
    return total, w


@jit(simplify=True)
def simplified(x, y, out, seen):
    total, w = 0.0, 0
    for k in range(x.size):
        w, v = _step(k, x, y, out, seen, w)
        total += v
    return total, w
"""


def test_a_simplified_kernel_gives_the_same_bits_with_fewer_reference_counts(tmp_path):
    """``jit(simplify=True)``: the same results as the plain kernel, bit for bit, its inlined
    helper's array arguments without the reference-count calls the plain kernel keeps, and no
    warning that nothing in it runs in parallel (numba's setting restored afterwards)."""
    import warnings

    src = tmp_path / "kern_simplify.py"
    src.write_text(_SIMPLIFY)
    mod = _kernel_module(src, "kern_simplify")
    rng = np.random.default_rng(5)
    x, y = rng.random(1000), rng.random(1000)
    before = numba.config.DISABLE_PERFORMANCE_WARNINGS
    results = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for kernel in (mod.plain, mod.simplified):
            out, seen = np.zeros(3000), np.zeros(1, dtype=np.int64)
            results.append((kernel(x, y, out, seen), out, seen))
    assert not [w for w in caught if issubclass(w.category, numba.NumbaPerformanceWarning)]
    assert numba.config.DISABLE_PERFORMANCE_WARNINGS == before
    (t0, out0, seen0), (t1, out1, seen1) = results
    assert t0 == t1 and out0.tobytes() == out1.tobytes() and seen0[0] == seen1[0] > 0
    assert t0[1] > 0  # the nested helper wrote
    counts = [
        next(iter(k.inspect_llvm().values())).count("@NRT_incref(")
        for k in (mod.plain, mod.simplified)
    ]
    assert counts[0] > 0 and counts[1] == 0


_TWIN = """from shoal.jit import jit, prange


@jit(parallel=True)
def doubled(x):
    out = x.copy()
    for k in prange(x.size):
        out[k] = 2.0 * x[k]
    return out
"""


def test_a_parallel_call_loads_the_serial_twin_for_the_thread_tuners_probe_steps(
    tmp_path, monkeypatch
):
    src = tmp_path / "kern_twin.py"
    src.write_text(_TWIN)
    x = np.arange(float(jit_config.PARALLEL_MIN))
    first = _kernel_module(src, "kern_twin_first")
    assert first.doubled.serial(x)[3] == 6.0  # the serial variant compiled and cached
    monkeypatch.setattr(jit_config, "_THREADS", 2)
    monkeypatch.setattr(jit_config, "_AUTO", False)  # a fixed thread count: no probe steps
    fixed = _kernel_module(src, "kern_twin_fixed")
    assert fixed.doubled(x)[3] == 6.0 and len(fixed.doubled.parallel.signatures) == 1
    assert fixed.doubled.serial.signatures == []  # not loaded: never called
    monkeypatch.setattr(jit_config, "_AUTO", True)
    tuned = _kernel_module(src, "kern_twin_tuned")
    assert tuned.doubled(x)[3] == 6.0
    assert len(tuned.doubled.serial.signatures) == 1  # loaded at the first parallel call
    assert not tuned.doubled.serial.stats.cache_misses  # from the cache, compiling nothing
    monkeypatch.setattr(jit_config, "_THREADS", 1)
    assert tuned.doubled(x)[3] == 6.0 and not tuned.doubled.serial.stats.cache_misses


_LOAD_PROBE = """
import json
from shoal.onboard.batch import tables
t = tables.OriginTables(600)
t.load_kernels()
kernels = [tables._capacity_bound, tables._rehash_rows, tables._new_origins.serial,
           tables._new_origins.parallel, tables._rehash.serial, tables._rehash.parallel]
print(json.dumps([len(k.signatures) + sum(k.stats.cache_misses.values()) for k in kernels]))
"""


def test_a_first_run_compiles_no_kernel_at_start_up_that_it_may_never_call(tmp_path):
    """The protocol's table maintenance (loaded up front on a warm start) is compiled at its
    first call, not when the tables are made: on an empty cache, making them compiles none."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    out = subprocess.run([sys.executable, "-c", _LOAD_PROBE], env=env, check=True,
                         capture_output=True, text=True)  # fmt: skip
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [0] * 6
    assert "compiling kernels" not in out.stderr


def test_the_thread_tuner_probes_both_counts_and_keeps_the_faster(monkeypatch):
    monkeypatch.setattr(jit_config, "_use", lambda n: setattr(jit_config, "_THREADS", n))
    monkeypatch.setattr(jit_config, "_THREADS", 2)
    tuner = jit_config.ThreadTuner(2, period=10, probe=2, warm=3)
    seen = []
    for k in range(33):
        tuner.before()
        seen.append(jit_config.threads())
        one_faster = k < 20  # one thread is faster for the first two periods, then slower
        tuner.after(0.01 if (jit_config.threads() == 1) == one_faster else 0.02)
        assert jit_config.threads() == 2  # between steps, "auto" is every thread
    # warm steps on every thread, probes of 2 + 2 every 10 steps, the rest on the choice
    assert seen[:3] == [2, 2, 2]
    assert seen[3:13] == [1, 1, 2, 2, 1, 1, 1, 1, 1, 1]
    assert seen[13:23] == [1, 1, 2, 2, 1, 1, 1, 1, 1, 1]
    assert seen[23:33] == [1, 1, 2, 2, 2, 2, 2, 2, 2, 2]
    assert tuner.choices == [1, 1, 2]
    with pytest.raises(ValueError, match="need top > 1"):
        jit_config.ThreadTuner(1)
    with pytest.raises(ValueError, match="period >= 2 probe"):
        jit_config.ThreadTuner(2, period=3, probe=2)


def test_a_thread_tuner_only_for_auto_and_a_parallel_sized_run(monkeypatch):
    monkeypatch.setattr(jit_config, "auto_threads", lambda: 2)
    monkeypatch.setattr(jit_config, "_AUTO", True)
    tuner = jit_config.ThreadTuner.for_run(jit_config.PARALLEL_MIN)
    assert isinstance(tuner, jit_config.ThreadTuner)
    assert jit_config.ThreadTuner.for_run(jit_config.PARALLEL_MIN - 1) is None
    monkeypatch.setattr(jit_config, "_AUTO", False)  # the user set a number
    assert jit_config.ThreadTuner.for_run(10**6) is None
    monkeypatch.setattr(jit_config, "_AUTO", True)
    monkeypatch.setattr(jit_config, "auto_threads", lambda: 1)
    assert jit_config.ThreadTuner.for_run(10**6) is None


def test_a_run_whose_tuner_switches_threads_gives_the_one_thread_run():
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import Simulation

    if jit_config.auto_threads() < 2:
        pytest.skip("one thread is all numba has here")
    sc = load_scenario("open-flock", ["swarm.n=600", "duration=3", "interferers.0.outside=2"])

    def final(tuned: bool):
        jit_config.set_threads("auto" if tuned else 1)
        sim = Simulation(sc, events=False)
        if tuned:
            assert sim.thread_tuner is not None
            top = jit_config.auto_threads()
            sim.thread_tuner = jit_config.ThreadTuner(top, period=4, probe=1, warm=1)
        else:
            assert sim.thread_tuner is None
        for _ in range(20):
            sim.step()
        return sim.state.position.copy(), sim.state.velocity.copy(), sim.modes.copy()

    tuned, serial = final(True), final(False)
    for a, b in zip(tuned, serial, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_protocol_loads_the_expiry_kernels_only_under_the_rules_that_expire(monkeypatch):
    """The tombstones' room check and the expiry bound run only under the robust rules: a
    run of the paper's rules (``evasion``) does not load them at start-up; the tables' own
    maintenance, which both rule sets call, it loads under both."""
    from shoal.onboard.batch import protocol, tables
    from shoal.onboard.params import ProtocolParams

    asked: list[str] = []
    record = lambda kernel, *args: asked.append(kernel.py_func.__name__) or False  # noqa: E731
    monkeypatch.setattr(protocol, "load_cached", record)
    monkeypatch.setattr(tables, "load_cached", record)
    upkeep = ["_capacity_bound", "_rehash_rows", "_new_origins", "_rehash"]
    protocol.BatchProtocol(5, ProtocolParams(rules="paper")).load_kernels()
    assert asked == upkeep
    asked.clear()
    protocol.BatchProtocol(5, ProtocolParams(rules="robust")).load_kernels()
    assert asked == [*upkeep, "_tombstones_settled", "expiring"]
