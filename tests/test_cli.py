import json

from typer.testing import CliRunner

from shoal.cli import app

runner = CliRunner()


def test_run_default_scenario_writes_folder(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", "--duration", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "evasion" in res.output and "run folder" in res.output
    assert json.loads((out / "metrics.json").read_text())["metrics"]["n_steps"] == 20


def test_run_with_set_and_seed(tmp_path):
    out = tmp_path / "r"
    res = runner.invoke(
        app,
        [
            "run",
            "open-flock",
            "--set",
            "swarm.n=15",
            "--set",
            "escape.k=12",
            "--seed",
            "4",
            "--duration",
            "1",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    text = (out / "scenario.yaml").read_text()
    assert "seed: 4" in text and "n: 15" in text


def test_bad_field_exits_2_without_traceback():
    res = runner.invoke(app, ["run", "--set", "escape.d_e1=50"])
    assert res.exit_code == 2
    assert "Traceback" not in res.output
    assert "d_e1 = 50.0 must be smaller than d_e2" in res.output


def test_bad_flag_values_exit_2():
    assert runner.invoke(app, ["run", "--duration", "-1"]).exit_code == 2
    assert runner.invoke(app, ["run", "--seed", "-3"]).exit_code == 2
    assert runner.invoke(app, ["run", "--set", "novalue"]).exit_code == 2
    assert runner.invoke(app, ["run", "--bogus"]).exit_code == 2
    res = runner.invoke(app, ["run", "no-such-scenario"])
    assert res.exit_code == 2 and "no such built-in scenario" in res.output


def test_scenarios_lists_builtins():
    res = runner.invoke(app, ["scenarios"])
    assert res.exit_code == 0
    for name in ("evasion", "no-evasion", "enlarged-detection", "shock50", "open-flock"):
        assert name in res.output


def test_validate(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text("swarm:\n  positions: [[0, 0, 0], [3, 0, 0]]\n")
    res = runner.invoke(app, ["validate", str(good)])
    assert res.exit_code == 0 and "valid" in res.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("swarm:\n  positions: [[0, 0, 0]]\nparams:\n  min_gap: -1\n")
    res = runner.invoke(app, ["validate", str(bad)])
    assert res.exit_code == 2
    assert "params.min_gap = -1" in res.output and "greater than 0" in res.output
    broken = tmp_path / "broken.yaml"
    broken.write_text("swarm: [\n")
    res = runner.invoke(app, ["validate", str(broken)])
    assert res.exit_code == 2 and "cannot read" in res.output


def test_plot_writes_figures(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["run", "--duration", "25", "--out", str(out)]).exit_code == 0
    res = runner.invoke(app, ["plot", str(out)])
    assert res.exit_code == 0, res.output
    for name in ("positions", "interferer_distance", "agent_distance", "modes", "shock_alarm"):
        assert (out / f"{name}.png").stat().st_size > 5000, name
    res = runner.invoke(app, ["plot", str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "not a folder" in res.output
    (tmp_path / "empty").mkdir()
    res = runner.invoke(app, ["plot", str(tmp_path / "empty")])
    assert res.exit_code == 2 and "no agents.parquet" in res.output


def test_rerun_skips_a_complete_run_and_protects_other_results(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["run", "--duration", "1", "--out", str(out)]).exit_code == 0
    stamp = (out / "metrics.json").stat().st_mtime_ns
    res = runner.invoke(app, ["run", "--duration", "1", "--out", str(out)])
    assert res.exit_code == 0 and "already holds this complete run" in res.output
    assert (out / "metrics.json").stat().st_mtime_ns == stamp
    res = runner.invoke(app, ["run", "--duration", "1", "--seed", "3", "--out", str(out)])
    assert res.exit_code == 2 and "another scenario, seed or version of shoal" in res.output
    res = runner.invoke(
        app, ["run", "--duration", "1", "--seed", "3", "--out", str(out), "--force"]
    )
    assert res.exit_code == 0
    assert "seed: 3" in (out / "scenario.yaml").read_text()


def test_bad_thread_count_exits_2_naming_the_range():
    import numba

    top = numba.config.NUMBA_NUM_THREADS
    res = runner.invoke(app, ["run", "--threads", str(top + 1), "--duration", "1"])
    assert res.exit_code == 2
    assert f"--threads = {top + 1}" in res.output and f"from 1 to {top}" in res.output
    assert "Traceback" not in res.output
    res = runner.invoke(app, ["run", "--threads", "several", "--duration", "1"])
    assert res.exit_code == 2 and "--threads = 'several': must be auto or an integer" in res.output


def test_one_thread_runs_every_kernel_serial(tmp_path):
    import shoal.jit as jit_config

    before = jit_config.threads()
    try:
        res = runner.invoke(app, ["run", "--threads", "1", "--duration", "1", "--out",
                                  str(tmp_path / "r")])  # fmt: skip
        assert res.exit_code == 0, res.output
        assert jit_config.threads() == 1 and not jit_config.parallel_for(10**6)
    finally:
        jit_config.set_threads(before)
    assert jit_config.parallel_for(10**6) == (before > 1)


_GC_PROBE = """
import gc, sys
sys.argv = ["shoal", "scenarios"]  # the command (shoal.sim.stopping.is_command)
from shoal.cli import main
every = gc.get_threshold()[0]
try:
    main()
except SystemExit as stop:
    print("exit", stop.code, "every", every, "frozen", gc.get_freeze_count() > 1000)
"""


def test_the_command_collects_garbage_seldom_and_freezes_the_collector_as_it_ends():
    """The command's start-up makes many objects and little garbage: the collector runs
    every 20,000 new objects (not Python's 700) from the command's first import on, and what
    the interpreter's teardown would collect (numba's and pydantic's objects) is frozen when
    the command ends; its exit code stands. Imported as a library, shoal leaves the collector
    as it is."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _GC_PROBE], check=True,
                         capture_output=True, text=True).stdout  # fmt: skip
    assert out.strip().splitlines()[-1] == "exit 0 every 20000 frozen True"
    probe = "import gc; t = gc.get_threshold(); import shoal.cli; print(gc.get_threshold() == t)"
    library = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True,
                             text=True).stdout  # fmt: skip
    assert library.strip().splitlines()[-1] == "True"


def test_python_dash_m_shoal_is_the_command():
    # `python -m shoal` runs the console script's entry point: its usage, its one-line errors
    # and their exit code
    import subprocess
    import sys

    shown = subprocess.run([sys.executable, "-m", "shoal", "--help"], capture_output=True,
                           text=True, timeout=120)  # fmt: skip
    assert shown.returncode == 0 and shown.stdout.startswith("Usage: python -m shoal [OPTIONS]")
    bad = subprocess.run([sys.executable, "-m", "shoal", "run", "nosuch"], capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    lines = bad.stderr.strip().splitlines()
    assert bad.returncode != 0
    assert len(lines) == 1 and lines[0].startswith("error: scenario 'nosuch': no such built-in")


def test_python_dash_m_shoal_starts_as_the_command():
    # run as `python -m shoal` (the module shoal.__main__), shoal.cli takes the command's
    # start-up: its signal handling while it imports, and the collector's threshold
    import subprocess
    import sys

    code = (
        "import gc, runpy, sys\n"
        "sys.argv = ['/somewhere/__main__.py', 'scenarios']\n"
        "try:\n"
        "    runpy.run_module('shoal', run_name='__main__', alter_sys=True)\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('threshold', gc.get_threshold()[0])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert out.stdout.strip().splitlines()[-1] == "threshold 20000", out.stderr[-2000:]


def test_a_controller_module_that_fails_as_it_is_imported_is_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name, body, why in [
        ("exits.py", "import sys\nsys.exit(3)\n", "SystemExit: 3"),
        ("raises.py", "raise RuntimeError('at import')\n", "RuntimeError: at import"),
        ("broken.py", "def f(:\n", "SyntaxError"),
    ]:
        (tmp_path / name).write_text(body)
        spec = f"{name}:factory"
        res = runner.invoke(app, ["run", "--duration", "1", "--controller", spec])
        lines = res.stderr.strip().splitlines()
        assert res.exit_code == 2 and len(lines) == 1, res.output
        assert lines[0].startswith(f"error: --controller {spec}: cannot import it ({why}")


def test_version_prints_the_installed_version_in_one_line():
    import shoal

    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output == f"shoal {shoal.__version__}\n"
    assert shoal.__version__[0].isdigit()
