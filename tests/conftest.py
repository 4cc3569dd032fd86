"""What every test shares: the thread setting of shoal's parallel kernels comes back after each
test. A run inside a test may set it (a sweep's run function and an ensemble chunk take one
thread, the way their worker processes do); left so, every later test in the process would
run the parallel kernels' serial variants, and a test of the parallel ones would compare the
serial run with itself."""

from __future__ import annotations

import pytest

import shoal.jit


@pytest.fixture(autouse=True)
def _threads_come_back():
    before, setting = shoal.jit.threads(), shoal.jit.thread_setting()
    yield
    if shoal.jit.threads() != before or shoal.jit.thread_setting() != setting:
        shoal.jit.set_threads(setting)
