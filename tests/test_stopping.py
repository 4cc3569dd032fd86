"""Signals from the first instruction: Ctrl-C and SIGTERM at any moment of the ``shoal``
command exit 130 without a traceback and leave a truthful folder; a sweep's workers die
with it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from shoal.sim.stopping import alive, catches, descendants

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "SHOAL_DEBUG": ""}


def _start(*args: str) -> subprocess.Popen:
    # Ctrl-C's default disposition in the child, whatever this test run inherited (started as
    # a background job, a shell leaves SIGINT ignored, and exec keeps it ignored)
    return subprocess.Popen(
        [sys.executable, "-m", "shoal.cli", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip


def _wait_for_handlers(proc: subprocess.Popen) -> None:
    """Until shoal's first instruction ran (before it, the interpreter itself is starting:
    a signal then acts as on any program, before shoal exists)."""
    deadline = time.monotonic() + 60
    while not catches(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.001)


def _truthful(folder: Path) -> None:
    """What a stopped run's folder must say: nothing, or its state with evidence."""
    from shoal.sim.recording import verify_tables

    if not (folder / "metrics.json").exists():
        assert {p.name for p in folder.iterdir()} <= {".lock", "scenario.yaml"} if (
            folder.exists()
        ) else True
        return
    doc = json.loads((folder / "metrics.json").read_text())
    assert doc["status"] in ("interrupted", "complete"), doc
    if doc["status"] == "interrupted" and doc["steps_run"] > 0:
        assert (folder / "checkpoint.pkl").exists()
    if (folder / "progress.json").exists():
        assert verify_tables(folder) is None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("delay", [0.0, 0.25, 1.0, 2.5])
def test_a_signal_at_any_moment_exits_130_without_a_traceback(tmp_path, sig, delay):
    folder = tmp_path / "r"
    proc = _start("run", "evasion", "--duration", "200", "--out", str(folder))
    _wait_for_handlers(proc)
    time.sleep(delay)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err and "Traceback" not in out
    assert len(err.strip().splitlines()) <= 2, err
    _truthful(folder)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_kill_minus_nine_of_a_sweep_leaves_no_process(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text(
        yaml.safe_dump(
            {"name": "k", "scenario": "evasion", "set": ["duration=4"], "seeds": 40, "chunk": 1}
        )
    )
    proc = _start("sweep", str(spec), "--out", str(tmp_path / "sw"), "--jobs", "2", "--no-report")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(descendants(proc.pid)) < 3:
        time.sleep(0.02)  # two workers and the resource tracker, still starting
    kids = descendants(proc.pid)
    assert len(kids) >= 3
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(5)
    assert [k for k in kids if alive(k)] == []


@pytest.fixture(scope="module")
def campaigns(request, tmp_path_factory):
    """The selected campaigns of scripts/stop_campaign.py, started together at the first one's
    test (each waits mostly on its signals' random moments: side by side they take about as
    long as the longest instead of their sum); campaign -> its process."""
    script = ROOT / "scripts" / "stop_campaign.py"
    wanted = [item.callspec.params for item in request.session.items
              if getattr(item, "originalname", "") == "test_the_stop_campaigns"]  # fmt: skip
    procs = {}
    for params in wanted:
        work = tmp_path_factory.mktemp(params["campaign"])
        procs[params["campaign"]] = subprocess.Popen(
            [sys.executable, str(script), params["campaign"], "--trials", str(params["trials"]),
             "--work", str(work)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
        )  # fmt: skip
    yield procs
    for proc in procs.values():
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.slow
@pytest.mark.parametrize(("campaign", "trials"), [("signals", 10), ("sigkill", 10),
                                                  ("double", 10), ("sweepkill", 5),
                                                  ("sweepstop", 4)])  # fmt: skip
def test_the_stop_campaigns(campaigns, campaign, trials):
    """The campaigns of scripts/stop_campaign.py, shortened (the full ones: its docstring)."""
    out, err = campaigns[campaign].communicate(timeout=3600)
    assert campaigns[campaign].returncode == 0, out[-3000:] + err[-2000:]


def test_a_signal_whose_interrupt_a_library_swallowed_still_stops_the_run(tmp_path, monkeypatch):
    from shoal.sim import stopping
    from shoal.sim.runs import run_status
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import run

    monkeypatch.setattr(stopping, "requested", "SIGINT")  # the handler ran; its error was lost
    with pytest.raises(KeyboardInterrupt):
        run(load_scenario("evasion", ["duration=3"]), tmp_path / "r")
    doc = run_status(tmp_path / "r")
    assert doc["status"] == "interrupted" and doc["steps_run"] == 0  # at its first check


def test_a_sigterm_a_destructor_swallowed_while_the_run_is_built_still_stops_it(
    tmp_path, monkeypatch
):
    """SIGTERM landing while a destructor runs (its ``KeyboardInterrupt`` ignored by Python)
    during the simulation's build: the run still stops at its first check, its folder
    ``interrupted``, instead of running to the end."""
    from shoal.onboard.controller import SwarmController
    from shoal.sim.runs import run_status
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import run

    swallowed = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: swallowed.append(u.exc_type))

    class Freed:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)  # the handler runs in here

    def factory(k, params, config):
        if k == 0:
            Freed()  # freed at once: the signal's interrupt is raised in its destructor
        return SwarmController(k, params, config)

    with pytest.raises(KeyboardInterrupt):
        run(load_scenario("evasion", ["duration=3"]), tmp_path / "r", controller=factory)
    assert swallowed == [KeyboardInterrupt]  # the destructor's error was ignored, as Python does
    doc = run_status(tmp_path / "r")
    assert doc["status"] == "interrupted" and doc["steps_run"] == 0
    assert signal.getsignal(signal.SIGTERM) is not None  # the run gave its handler back



def _scenarios_show(tmp_path: Path, body: str) -> subprocess.CompletedProcess:
    """``python -m shoal.cli scenarios --show evasion`` with ``builtin_scenarios`` replaced
    by a function of ``body`` (a ``sitecustomize`` on the path: before shoal's first line)."""
    (tmp_path / "sitecustomize.py").write_text(
        "import os, signal, sys, time\n"
        "import shoal.sim.scenario\n"
        f"def builtin_scenarios():\n{body}"
        "shoal.sim.scenario.builtin_scenarios = builtin_scenarios\n"
    )
    env = {**ENV, "PYTHONPATH": os.pathsep.join([str(tmp_path), ENV["PYTHONPATH"]])}
    return subprocess.run(
        [sys.executable, "-m", "shoal.cli", "scenarios", "--show", "evasion"],
        capture_output=True, text=True, env=env, timeout=300,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip


def test_an_interrupt_inside_a_libraries_exec_still_exits_130(tmp_path):
    """A signal landing while a library runs ``exec`` of a string (dataclasses, pydantic:
    code built during the heavy imports) is handled like any other: ``interrupted`` and exit
    130 from ``python -m shoal.cli``, not a death by SIGINT (CPython's mark of an unhandled
    KeyboardInterrupt, which a string's ``exec`` leaves even when it is caught)."""
    res = _scenarios_show(
        tmp_path,
        "    sys.modules['__main__'].err_console.print('', end='')  # its imports first\n"
        "    exec('import os, signal, time\\nos.kill(os.getpid(), signal.SIGINT)\\n"
        "time.sleep(30)')\n",
    )
    assert (res.returncode, res.stderr.strip()) == (130, "interrupted"), res


def test_an_interrupt_a_library_turned_into_its_own_error_still_exits_130(tmp_path):
    """SIGTERM while a library catches the ``KeyboardInterrupt`` and raises its own error
    (pydantic-core building a schema: a ``SchemaError``): ``interrupted`` and exit 130, not
    a failed command."""
    res = _scenarios_show(
        tmp_path,
        "    try:\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "        time.sleep(30)\n"
        "    except KeyboardInterrupt:\n"
        "        raise RuntimeError('a schema that could not be built') from None\n",
    )
    assert (res.returncode, res.stderr.strip()) == (130, "interrupted"), res


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_interpreter_tears_down_keeps_the_exit_code(tmp_path, sig):
    """A signal after the command finished, while the interpreter frees its modules (their
    signals' default actions back): the finished command's exit code, not a death by it."""
    (tmp_path / "sitecustomize.py").write_text(
        "import os, time\n"
        "class _Late:  # freed with the modules, after the signal module's own teardown\n"
        f"    def __del__(self, kill=os.kill, pid=os.getpid(), sleep=time.sleep):\n"
        f"        kill(pid, {int(sig)})\n"
        "        sleep(0.5)\n"
        "_late = _Late()\n"
    )
    env = {**ENV, "PYTHONPATH": os.pathsep.join([str(tmp_path), ENV["PYTHONPATH"]])}
    res = subprocess.run(
        [sys.executable, "-m", "shoal.cli", "scenarios"], capture_output=True, text=True,
        env=env, timeout=300, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    assert (res.returncode, res.stderr) == (0, ""), res
    assert "evasion" in res.stdout


def test_a_destructor_error_after_the_interrupt_is_not_printed(monkeypatch, capsys):
    # a signal inside a kernel's compilation leaves llvmlite's output half-built: its __del__
    # raises at teardown, which must not print a traceback after the one 'interrupted' line
    import gc

    from shoal.sim import stopping

    class HalfBuilt:
        def __del__(self):
            raise AttributeError("'OutputString' object has no attribute '_owned'")

    monkeypatch.setattr(sys, "unraisablehook", sys.__unraisablehook__)
    monkeypatch.setattr(stopping, "requested", None)
    HalfBuilt()
    gc.collect()
    assert "_owned" in capsys.readouterr().err  # before an interrupt: Python's own report
    monkeypatch.setattr(stopping, "install", lambda handler: None)
    with pytest.raises(KeyboardInterrupt):
        stopping.interrupt_once(signal.SIGTERM, None)
    assert sys.unraisablehook is stopping.quiet_after_interrupt
    HalfBuilt()
    gc.collect()
    assert capsys.readouterr().err == ""


_DESTRUCTOR_SIGTERM = """
import os, signal
from shoal.sim.simulate import _sigterm_interrupts
from shoal.sim.stopping import DeferSignals

class Freed:  # an object whose destructor runs when the signal lands (llvmlite's output)
    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(100000):  # the handler runs in here, inside the destructor
            pass

stop = DeferSignals()
with _sigterm_interrupts(stop):
    obj = Freed()
    del obj
    print("kept", stop.requested, stop.raised)
"""


def test_a_sigterm_inside_a_destructor_is_kept_and_prints_no_traceback():
    """A run's SIGTERM raises KeyboardInterrupt where the run is; landing in a destructor,
    Python swallows it and would print it with a traceback: the stop is kept for the next
    check and nothing is printed (the command ends in its one ``interrupted`` line)."""
    proc = subprocess.run([sys.executable, "-c", _DESTRUCTOR_SIGTERM], capture_output=True,
                          text=True, env=ENV, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "kept SIGTERM SIGTERM"
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr


def test_the_quiet_hook_passes_on_what_is_no_interrupt(monkeypatch):
    """quiet_after_interrupt drops only a KeyboardInterrupt before the command's interrupt;
    another error a destructor raises is Python's to print."""
    from types import SimpleNamespace

    from shoal.sim import stopping

    seen = []
    monkeypatch.setattr(stopping, "requested", None)
    monkeypatch.setattr(sys, "__unraisablehook__", seen.append)
    stopping.quiet_after_interrupt(SimpleNamespace(exc_value=KeyboardInterrupt("SIGTERM")))
    assert seen == []
    other = SimpleNamespace(exc_value=ValueError("x"))
    stopping.quiet_after_interrupt(other)
    assert seen == [other]
