"""What every test shares: the thread setting of shoal's parallel kernels comes back after each
test. A run inside a test may set it (a sweep's run function and an ensemble chunk take one
thread, the way their worker processes do); left so, every later test in the process would
run the parallel kernels' serial variants, and a test of the parallel ones would compare the
serial run with itself. The import of a script of ``scripts/`` (``load_script``), and a
SIGTERM that a library turns into its own error while a simulation is built
(``signal_in_build``).

Ctrl-C reaches the tests: a shell starts a background job (``pytest ... &``) with SIGINT
ignored, and shoal leaves an ignored signal ignored (a command under ``nohup`` or in the
background keeps running), so the tests that send SIGINT to their own process would see it
go nowhere. The suite's processes take SIGINT as Python does by default, set before shoal is
imported (:mod:`shoal.sim.stopping` notes at import which signals were ignored)."""

from __future__ import annotations

import signal

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

import importlib.util
import sys
from pathlib import Path

import pytest

import shoal.jit


@pytest.fixture(autouse=True)
def _threads_come_back():
    before, setting = shoal.jit.threads(), shoal.jit.thread_setting()
    yield
    if shoal.jit.threads() != before or shoal.jit.thread_setting() != setting:
        shoal.jit.set_threads(setting)


@pytest.fixture(scope="session")
def load_script():
    """``load_script(name)`` imports ``scripts/<name>.py`` as the module ``name`` (registered in
    ``sys.modules`` until the session ends, so its dataclasses resolve) and returns it."""
    loaded: list[str] = []

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        loaded.append(name)
        spec.loader.exec_module(module)
        return module

    yield load
    for name in loaded:
        sys.modules.pop(name, None)


@pytest.fixture
def signal_in_build(monkeypatch):
    """``signal_in_build(nth)``: the ``nth`` simulation built from then on (1: the next) meets
    a SIGTERM while it is built (signals act at once there) that a library turns into its own
    error, as pydantic-core does when it builds a schema (it catches the
    ``KeyboardInterrupt`` and raises a ``SchemaError``); ``signal_in_build(None)`` puts the
    build back."""
    import os
    import time

    from shoal.sim.simulate import Simulation

    real = Simulation.__init__

    def arm(nth: int | None) -> None:
        if nth is None:
            monkeypatch.setattr(Simulation, "__init__", real)
            return
        built = []

        def build(self, *args, **kw):
            built.append(1)
            if len(built) == nth:
                try:
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(30)
                except KeyboardInterrupt:
                    raise RuntimeError("a schema that could not be built") from None
            real(self, *args, **kw)

        monkeypatch.setattr(Simulation, "__init__", build)

    return arm
