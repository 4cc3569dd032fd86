"""The threading configuration shoal sets before numba starts (shoal.jit)."""

import json
import os
import subprocess
import sys

import numba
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
