"""Bad input: every defect of the bad-input campaign, with its input, exit code and message.

Exit codes: 2 for bad input, 1 for a run that failed, 130 on Ctrl-C; every failure is one
line on stderr (two with a hint) and no traceback unless --debug or SHOAL_DEBUG=1.
"""

from __future__ import annotations

import errno
import json
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from shoal.cli import app
from shoal.config import ConfigModel
from shoal.inputs import MAX_FILE_BYTES, folder_name, load_yaml
from shoal.jit import COMPILE_NOTICE
from shoal.onboard.params import ParamsError, SwarmParams
from shoal.sim.scenario import FLOOD_PAIR_BYTES, Scenario, load_scenario

runner = CliRunner()

TWO = "swarm:\n  positions: [[0, 0, 0], [3, 0, 0]]\n"


def cli(*args: str, env: dict[str, str] | None = None):
    """Run the CLI in-process; return (exit code, stdout, stderr lines). The first kernel
    compile of a process prints :data:`COMPILE_NOTICE` (an empty numba cache, as in a fresh
    environment): it is no part of the failure's line and is left out."""
    res = runner.invoke(app, list(args), env={"SHOAL_DEBUG": "", **(env or {})})
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and ln != COMPILE_NOTICE]
    return res.exit_code, res.stdout, lines, res


def rejected(*args: str, match: str, code: int = 2) -> str:
    """Assert the CLI refuses in one line (or two, with a hint) containing ``match``."""
    exit_code, _, lines, res = cli(*args)
    assert exit_code == code, (exit_code, res.stdout, lines)
    assert 1 <= len(lines) <= 2, lines
    assert lines[0].startswith("error: ")
    assert match in lines[0], lines[0]
    assert "Traceback" not in res.stdout + res.stderr
    return lines[0]


def write(tmp_path: Path, text: str | bytes, name: str = "s.yaml") -> str:
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return str(path)


# -- 1. non-finite, absurd, boolean and degenerate values are refused -------------------------


def test_nan_velocity_is_refused():
    rejected(
        "run",
        "--set",
        "swarm.velocities=[[.nan,0,0],[0,0,0],[0,0,0]]",
        match="swarm.velocities.0.0 = nan: Input should be a finite number",
    )


def test_inf_gain_is_refused():
    rejected("validate", "evasion", "--set", "escape.k=.inf", match="escape.k = inf: Input should")


@pytest.mark.parametrize(
    ("override", "bound"),
    [
        ("swarm.vehicle.max_speed=1e300", "swarm.vehicle.max_speed = '1e300': Input should be "
         "less than or equal to 100"),
        ("escape.k=1e300", "params.escape.k = '1e300': Input should be less than or equal to "
         "1000000"),
        ("swarm.vehicle.acceleration_gain=1e300", "less than or equal to 1000"),
        ("radio.latency=1e9", "radio.latency = '1e9': Input should be less than or equal to 60"),
        ("sensing.neighbors.latency=1e9", "less than or equal to 60"),
        ("duration=1e12", "duration = '1e12': Input should be less than or equal to 86400"),
        ("controller.estimator.track_timeout=1e300", "less than or equal to 86400"),
    ],
)  # fmt: skip
def test_absurd_magnitudes_are_refused_with_their_bound(override, bound):
    rejected("validate", "evasion", "--set", override, match=bound)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("sensing.neighbors.uvdar.full_range=20",
         "'sensing.neighbors.uvdar.full_range=20': sensing.neighbors: uvdar: max_range (15 m, "
         "its default) must exceed full_range (20 m)"),
        ("sensing.interferers.uvdar.max_range=5",
         "uvdar: max_range (5 m) must exceed full_range (12 m, its default)"),
        ("sensing.interferers.range=4",  # the interferer sensor's defaults scale with range
         "uvdar: max_range (5 m, its default) must exceed full_range (12 m)"),
    ],
)  # fmt: skip
def test_a_uvdar_range_against_the_others_default_is_refused_before_the_run(override, match):
    sets = ["--set", override]
    if override.startswith("sensing.interferers.range"):
        sets += ["--set", "sensing.interferers.uvdar.full_range=12"]
    rejected("validate", "evasion", *sets, match=match)


def test_a_generator_radius_too_small_for_its_agents_is_refused_in_one_line(tmp_path):
    # the memory estimate's density at 1e-300 m once overflowed (an OverflowError, exit 1);
    # the radius is now refused before any estimate, and before the run draws a position
    line = rejected(
        "run", "hostile-neighbour", "--duration", "1", "--out", str(tmp_path / "o"), "--set",
        "swarm.generator.radius=1e-300",
        match="generator.radius = 1e-300 m holds at most 1 agent 2.5 m apart (a random "
        "placement jams beyond that), not n = 12: give a radius well above 4.36 m (left out, "
        "it is sized to the spacing: 12.2 m) or swarm.n <= 1",
    )  # fmt: skip
    assert line.startswith("error: --set 'swarm.generator.radius=1e-300': swarm: generator.")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("scenario", "sets", "match"),
    [
        # forest's 5 m disc holds 14 agents 2.5 m apart (10 ship): 100 would jam every throw
        ("forest", ["swarm.n=100"], "generator.radius = 5 m holds at most 14 agents 2.5 m "
         "apart (a random placement jams beyond that), not n = 100: give a radius well above "
         "15.6 m (left out, it is sized to the spacing: 35.4 m) or swarm.n <= 14"),
        ("forest", ["swarm.n=15"], "not n = 15: give a radius well above 5.07 m"),
        # a ball of 3 m at 2.5 m spacing: 16 agents, not shock50's 50
        ("shock50", ["swarm.generator.radius=3"], "generator.radius = 3 m holds at most 16 "
         "agents 2.5 m apart (a random placement jams beyond that), not n = 50"),
        # a million agents in a 50 m disc: once a dart throw of 4 million candidates that
        # paired each with its ~10,000 neighbours (memory without bound)
        ("faults", ["swarm.n=1000000", "swarm.generator.radius=50"],
         "holds at most 920 agents 2.5 m apart"),
        ("forest", ["swarm.generator.kind=ball"],
         "swarm.generator.kind = 'ball' needs dimensions: 3 (use 'disc')"),
    ],
)  # fmt: skip
def test_a_generator_that_cannot_place_its_swarm_is_refused_by_validate(scenario, sets, match):
    argv = [a for s in sets for a in ("--set", s)]
    rejected("validate", scenario, *argv, match=match)


@pytest.mark.parametrize(("kind", "radius"), [("disc", 5.0), ("disc", 12.0), ("ball", 3.0),
                                              ("ball", 6.0)])  # fmt: skip
def test_a_generator_is_refused_only_beyond_what_its_dart_throw_places(kind, radius):
    """The capacity is an upper bound of the dart throw: asked for twice as many agents, a
    throw places no more than it, so no swarm the generator could place is refused."""
    from shoal.sim.scenario import GeneratorConfig
    from shoal.sim.simulate import _throw_once

    gen = GeneratorConfig(kind=kind, radius=radius, min_spacing=2.5)
    fit = gen.capacity(radius)
    dims = 2 if kind == "disc" else 3
    for seed in range(3):
        placed = len(_throw_once(2 * fit, radius, 2.5, dims, np.random.default_rng(seed)))
        assert fit / 3 < placed <= fit, (placed, fit)  # a bound, and not a loose one
    load_scenario("forest", ["swarm.n=14"])  # forest's disc holds 14: 14 validates


def test_too_many_control_steps_are_refused():
    rejected(
        "validate",
        "evasion",
        "--set",
        "timing={physics_dt: 0.0001, control_dt: 0.0001}",
        "--set",
        "duration=86400",
        match="864,000,000 control steps: at most 10,000,000",
    )


def test_zero_step_run_is_refused():
    rejected("run", "--duration", "0.01", match="the run would have 0 steps")


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("swarm.vehicle.max_speed=true", "swarm.vehicle.max_speed = true: expected a number, "
         "got a boolean"),
        ("swarm.positions=[[0,0,true],[3,0,0],[0,3,0]]", "swarm.positions[0][2] = true: "
         "expected a number"),
        ("seed=false", "seed = false: expected a number"),
        ("interferers=[{strategy: pursue_nearest, start: [true, 0, 0]}]", "start[0] = true"),
    ],
)  # fmt: skip
def test_booleans_are_not_numbers(override, message):
    rejected("validate", "evasion", "--set", override, match=message)


def test_a_boolean_where_a_boolean_goes_is_still_fine():
    sc = load_scenario("evasion", ["swarm.frozen=true", "record.events=false"])
    assert sc.swarm.frozen and not sc.record.events


def test_duplicate_keys_are_refused_naming_key_and_lines(tmp_path):
    path = write(tmp_path, TWO + "duration: 1\nseed: 2\nduration: 2\n")
    rejected(
        "validate",
        path,
        match="line 5: key 'duration' appears twice in one mapping (first on line 3)",
    )
    nested = write(tmp_path, "swarm:\n  positions: [[0, 0, 0]]\n  positions: [[1, 0, 0]]\n")
    rejected("validate", nested, match="line 3: key 'positions' appears twice")


def test_merge_keys_still_work(tmp_path):
    doc = load_yaml("base: &b {x: 1, y: 2}\nc:\n  <<: *b\n  x: 3\n")
    assert doc["c"] == {"x": 3, "y": 2}


def test_parameter_files_use_the_same_loader(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("escape:\n  k: 1\n  k: 2\n")
    with pytest.raises(ParamsError, match="key 'k' appears twice"):
        SwarmParams.from_yaml(path)


def test_empty_position_list_is_refused(tmp_path):
    path = write(tmp_path, "swarm:\n  positions: []\n")
    rejected("validate", path, match="swarm.positions = []: List should have at least 1 item")


def test_agents_closer_than_the_body_diameter_are_refused(tmp_path):
    path = write(tmp_path, "swarm:\n  positions: [[0, 0, 0], [3, 0, 0], [3.2, 0, 0]]\n")
    rejected(
        "validate",
        path,
        match="agents 1 and 2 are 0.2 m apart, closer than the body diameter "
        "2 * body_radius = 0.6 m",
    )
    stacked = write(tmp_path, "swarm:\n  positions: [[1, 1, 1], [1, 1, 1]]\n", "t.yaml")
    rejected("validate", stacked, match="agents 0 and 1 are 0 m apart")


def test_a_few_agents_check_and_count_every_pair_as_a_k_d_tree_would(monkeypatch):
    """Up to ``_FEW_POINTS`` positions the start's closest pair and the neighbour count of the
    memory estimate take every pair's distance (scipy.spatial not imported): the same pair,
    distance and count as the k-d tree of a larger swarm, in 2-D and 3-D."""
    from scipy.spatial import cKDTree

    from shoal.sim import scenario as scenario_module

    rng = np.random.default_rng(11)
    for k in range(300):
        n = int(rng.integers(2, scenario_module._FEW_POINTS + 1))
        pts = rng.random((n, 3)) * rng.uniform(1.0, 20.0)
        if k % 2:
            pts[:, 2] = 0.0
        below = float(rng.uniform(0.05, 2.0))
        few = scenario_module._closest_pair(pts, below)
        with monkeypatch.context() as m:
            m.setattr(scenario_module, "_FEW_POINTS", 0)
            assert scenario_module._closest_pair(pts, below) == few
    found = 0
    for k in range(20):
        n = int(rng.integers(2, 40))
        pos = (rng.random((n, 3)) * [12.0, 12.0, 3.0 * (k % 2)]).round(1).tolist()
        sc = load_scenario(None, [f"swarm.positions={json.dumps(pos)}", "swarm.body_radius=0.01"])
        rows = np.random.default_rng(0).choice(n, n, replace=False)
        counts = cKDTree(np.asarray(pos)).query_ball_point(
            np.asarray(pos)[rows], sc._pair_range(), return_length=True
        )
        assert sc._neighbors() == min(float(n - 1), float(np.mean(counts)) - 1)
        found += sc._neighbors() > 0
    assert found > 10


def test_interferer_start_inside_an_agent_is_refused(tmp_path):
    text = TWO + "interferers:\n  - {strategy: pursue_nearest, start: [3.1, 0, 0]}\n"
    rejected(
        "validate",
        write(tmp_path, text),
        match="interferers[0].start is 0.1 m from agent 1, closer than the body diameter",
    )
    # frame: swarm: the start is an offset from the centroid (1.5, 0, 0)
    offset = "{strategy: pursue_nearest, frame: swarm, start: [1.4, 0, 0]}"
    swarm_frame = TWO + f"interferers:\n  - {offset}\n"
    rejected("validate", write(tmp_path, swarm_frame, "f.yaml"), match="0.1 m from agent 1")


def test_generator_spacing_below_the_body_diameter_is_refused():
    # open-flock starts on a lattice (its spacing); the random disc has its min_spacing
    rejected(
        "validate",
        "open-flock",
        "--set",
        "swarm.generator.spacing=0.1",
        match="generator.spacing = 0.1 m is less than the body diameter",
    )
    rejected(
        "validate",
        "open-flock",
        "--set",
        "swarm.generator.kind=disc",
        "--set",
        "swarm.generator.min_spacing=0.1",
        match="generator.min_spacing = 0.1 m is less than the body diameter",
    )


def test_a_billion_agents_are_refused_with_the_memory_estimate():
    line = rejected(
        "validate", "open-flock", "--set", "swarm.n=1000000000", match="this run would need about"
    )
    assert "TB of memory (1,000,000,000 agents" in line and "more than this machine's" in line


def test_a_hundred_thousand_agents_for_a_minute_still_validate():
    code, out, lines, _ = cli("validate", "open-flock", "--set", "swarm.n=100000")
    assert code == 0 and not lines, lines
    assert "100000 agents, 600 steps" in out
    sc = load_scenario("open-flock", ["swarm.n=100000", "duration=60"])
    assert sc.memory_estimate() < 4e9


def test_the_memory_estimate_is_the_sum_of_its_parts_and_each_grows_with_what_it_counts():
    base = ["swarm.n=20000", "duration=10", "record.events=false"]
    sc = load_scenario("open-flock", base)
    parts = sc.memory_parts()
    assert sum(parts.values()) == sc.memory_estimate()
    assert parts["event log"] == 0 and all(v >= 0 for v in parts.values())
    # twice the agents: twice every per-agent part, the runtime and the metrics alike
    twice = load_scenario("open-flock", [*base, "swarm.n=40000"]).memory_parts()
    for name in ("agents", "tracks", "origin tables", "tombstones", "pairs"):
        assert twice[name] == pytest.approx(2 * parts[name], rel=0.01), name
    assert twice["runtime"] == parts["runtime"] and twice["metrics"] == parts["metrics"]
    # a denser start: more neighbours, so more tracks, pairs and wider origin tables
    dense = load_scenario("open-flock", [*base, "swarm.generator.spacing=2.4"]).memory_parts()
    assert dense["tracks"] > 1.5 * parts["tracks"] and dense["pairs"] > 1.5 * parts["pairs"]
    assert dense["origin tables"] == 2 * parts["origin tables"]  # the next power of two
    assert dense["agents"] == parts["agents"] and dense["tombstones"] == parts["tombstones"]
    # radio delay and the event log count per pair and per buffered row
    slow = load_scenario("open-flock", [*base, "radio.latency=0.35"]).memory_parts()
    assert slow["pairs"] > parts["pairs"] and slow["tracks"] == parts["tracks"]
    logged = load_scenario("open-flock", [*base, "record.events=true"]).memory_parts()
    assert logged["event log"] == 300 * sc.record.batch_rows
    # an alarm flood: only where the interferer can be detected before the run ends (it
    # starts 60 m outside at 0.9 x 2 m/s and is seen from 12 m: after 26.7 s)
    assert parts["alarm flood"] == 0
    long = load_scenario("open-flock", [*base, "duration=27"]).memory_parts()
    assert long["alarm flood"] == FLOOD_PAIR_BYTES * 20000 * sc._neighbors()
    assert load_scenario("open-flock", [*base, "duration=26.6"]).memory_parts()["alarm flood"] == 0
    late = [*base, "duration=27", "interferers.0.start_time=1"]
    assert load_scenario("open-flock", late).memory_parts()["alarm flood"] == 0
    alone = load_scenario("open-flock", [*base, "duration=27", "interferers=[]"]).memory_parts()
    assert alone["alarm flood"] == 0 and alone["pairs"] == long["pairs"]
    # UVDAR's identification tracks of a large swarm merged in place: 16 B a pair fewer
    large = ["swarm.n=200000", "duration=10", "record.events=false"]
    merged = load_scenario("open-flock", large).memory_parts()
    plain = load_scenario("open-flock", [*large, "sensing.neighbors.uvdar=null"]).memory_parts()
    assert plain["pairs"] == pytest.approx(10 * parts["pairs"], rel=1e-6)  # 10 times the pairs
    pairs = 200000 * sc._neighbors()  # the same neighbours an agent as at 20,000
    assert plain["pairs"] - merged["pairs"] == pytest.approx(16 * pairs, rel=1e-6)


def test_every_configuration_model_is_strict():
    from shoal.world.interferers import STRATEGIES
    from shoal.world.sensors.registry import ERROR_MODELS
    from shoal.world.vehicles.registry import VEHICLES

    seen, todo = set(), [Scenario]
    todo += [s.config_type for s in STRATEGIES]
    todo += [VEHICLES.model(t).config_class for t in VEHICLES.tags]
    todo += [ERROR_MODELS.model(t).config_class for t in ERROR_MODELS.tags]
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.add(cls)
        assert issubclass(cls, ConfigModel), cls
        assert cls.model_config["allow_inf_nan"] is False, cls
        assert cls.model_config["extra"] == "forbid", cls
        for field in cls.model_fields.values():
            for sub in _models_in(field.annotation):
                todo.append(sub)
    assert len(seen) > 20


def _models_in(annotation):
    import typing

    from pydantic import BaseModel

    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation
    for arg in typing.get_args(annotation):
        yield from _models_in(arg)


# -- 2. one line instead of a traceback -------------------------------------------------------


def test_non_utf8_file(tmp_path):
    path = write(tmp_path, b"name: caf\xe9\n" + TWO.encode())
    rejected("validate", path, match="not UTF-8 text (byte 0xe9 at offset 9, line 1)")


def test_yaml_nested_500_levels(tmp_path):
    path = write(tmp_path, TWO + "description: " + "[" * 500 + "]" * 500 + "\n")
    rejected("validate", path, match="the document nests more than 32 levels deep")


def test_rich_markup_in_names_and_keys_is_printed_as_is(tmp_path):
    path = write(tmp_path, "name: '[/]x[bold]'\n" + TWO)
    code, out, lines, _ = cli("validate", path)
    assert code == 0 and "([/]x[bold], 2 agents" in out, (out, lines)
    rejected("run", "--set", "a[/]b=1", match="a[/]b: unknown field")
    rejected("run", "--set", "name=[/]", match="name = ['/']: Input should be a valid string")


def test_infinite_duration_flag():
    rejected("run", "--duration", "inf", match="duration = 'inf': Input should be a finite number")
    rejected("run", "--duration", "nan", match="Input should be a finite number")


def test_dev_zero_and_other_non_regular_files(tmp_path):
    rejected("validate", "/dev/zero", match="/dev/zero: cannot read the scenario: not a regular")
    rejected("validate", str(tmp_path), match="it is a folder, not a scenario file")
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    rejected("validate", str(fifo), match="not a regular file")


def test_file_size_limit(tmp_path):
    path = tmp_path / "big.yaml"
    with open(path, "wb") as f:
        f.truncate(MAX_FILE_BYTES + 1)
    rejected("validate", str(path), match="more than the limit of 16,777,216 bytes")


def test_out_below_an_existing_file(tmp_path):
    (tmp_path / "afile").write_text("x")
    rejected(
        "run", "--duration", "0.5", "--out", str(tmp_path / "afile" / "sub"),
        match="afile/sub: Not a directory",
    )  # fmt: skip


def test_read_only_file_system(tmp_path, monkeypatch):
    def read_only(self, *args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(self))

    monkeypatch.setattr(Path, "mkdir", read_only)
    rejected(
        "run", "--duration", "0.5", "--out", str(tmp_path / "r"),
        match="cannot use " + str(tmp_path / "r") + ": Read-only file system",
    )  # fmt: skip


@pytest.mark.parametrize(
    "code, text",
    [(errno.ENOSPC, "No space left on device"), (errno.EFBIG, "File too large")],  # ulimit -f
)
def test_full_file_system_is_a_failed_run(tmp_path, monkeypatch, code, text):
    import shoal.sim.recording
    from shoal.cli import _ROOM_HINT
    from shoal.sim.runs import run_status

    def full(*args, **kwargs):
        raise OSError(code, text)

    monkeypatch.setattr(shoal.sim.recording.PartWriter, "flush", full)
    rejected(
        "run", "--duration", "0.5", "--out", str(tmp_path / "r"),
        match=f"the run failed writing its output: {text}", code=1,
    )  # fmt: skip
    _, _, lines, _ = cli("run", "--duration", "0.5", "--out", str(tmp_path / "r2"))
    assert lines[1:] == [f"hint: {_ROOM_HINT}"]
    doc = run_status(tmp_path / "r")  # metrics.json itself could still be written
    assert doc["status"] == "failed" and text in doc["error"]


def test_reproduce_out_is_an_existing_file(tmp_path):
    (tmp_path / "afile").write_text("x")
    rejected("reproduce", "--out", str(tmp_path / "afile"), match="exists and is not a folder")


def _run_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    code, _, lines, _ = cli("run", "--duration", "0.5", "--out", str(folder))
    assert code == 0, lines
    return folder


def test_truncated_metrics_json(tmp_path):
    folder = _run_folder(tmp_path)
    text = (folder / "metrics.json").read_text()
    (folder / "metrics.json").write_text(text[:40])
    rejected("metrics", str(folder), match="metrics.json: not a complete metrics file")
    rejected("plot", str(folder), match="cannot read the run's metrics.json: not JSON")
    rejected("run", "--duration", "0.5", "--out", str(folder), match="metrics.json cannot be read")


def test_plot_of_a_truncated_or_empty_run_folder(tmp_path):
    import pyarrow.parquet as pq

    folder = _run_folder(tmp_path)
    parts = sorted((folder / "agents.parquet").glob("part-*.parquet"))
    table = pq.read_table(parts[0])
    parts[0].write_bytes(parts[0].read_bytes()[:200])  # a damaged part (not shoal's doing)
    rejected("plot", str(folder), match="part-000000.parquet: the part is damaged")
    for part in parts:
        part.unlink()
    pq.write_table(table.slice(0, 0), parts[0])  # rows missing against progress.json
    rejected("plot", str(folder), match="part-000000.parquet: 0 rows, progress.json says")


def test_a_failure_while_simulating_exits_1_with_a_hint(monkeypatch, tmp_path):
    import shoal.sim.simulate

    def boom(self):
        raise RuntimeError("boom")

    monkeypatch.setattr(shoal.sim.simulate.Simulation, "step", boom)
    code, _, lines, _ = cli("run", "--duration", "0.5", "--out", str(tmp_path / "r"))
    assert code == 1 and lines == [
        "error: failed: RuntimeError: boom",
        "hint: run with --debug (or SHOAL_DEBUG=1) for the traceback",
    ]
    for k, (args, env) in enumerate(((("--debug", "run"), None), (("run",), {"SHOAL_DEBUG": "1"}))):
        out = str(tmp_path / f"d{k}")
        _, _, _, res = cli(*args, "--duration", "0.5", "--out", out, env=env)
        assert isinstance(res.exception, RuntimeError)  # the traceback is shown


def test_ctrl_c_exits_130(monkeypatch):
    import shoal.sim.scenario

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(shoal.sim.scenario, "load_scenario", interrupt)
    code, _, lines, _ = cli("validate", "evasion")
    assert code == 130 and lines == ["interrupted"]


def test_usage_errors_are_one_line_with_a_hint():
    code, _, lines, _ = cli("run", "--bogus")
    assert code == 2 and len(lines) == 2
    assert lines[0].startswith("error: No such option: --bogus") and lines[1].startswith("hint:")


# -- 3. small inputs stay cheap ---------------------------------------------------------------


def _laughs() -> str:
    text = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    prev = "a"
    for c in "bcdefghi":
        text += f"{c}: &{c} [" + ",".join([f"*{prev}"] * 9) + "]\n"
        prev = c
    return text + "name: *i\n"


def test_billion_laughs_is_refused_at_once(tmp_path):
    path = write(tmp_path, _laughs())
    assert len(_laughs()) < 1024
    start = time.perf_counter()
    rejected("validate", path, match="the document expands to more than 2,000,000 nodes")
    assert time.perf_counter() - start < 5
    rejected("validate", write(tmp_path, "a: &r [1, *r]\n", "r.yaml"), match="recursive")


def test_long_name_is_refused_quickly_and_shortly(tmp_path):
    path = write(tmp_path, "name: " + "n" * 100_000 + "\n" + TWO)
    start = time.perf_counter()
    line = rejected("validate", path, match="String should have at most 200 characters")
    assert time.perf_counter() - start < 5 and len(line) < 600


def test_error_messages_do_not_echo_the_input(tmp_path):
    positions = ",".join(f"[{3 * i}, 0, 'x']" for i in range(20_000))
    path = write(tmp_path, f"description: {'d' * 100_000}\nswarm:\n  positions: [{positions}]\n")
    assert Path(path).stat().st_size > 300_000
    code, _, lines, res = cli("validate", path)
    assert code == 2 and len(lines) == 1
    assert "20000 invalid field(s)" in lines[0] and "and 19995 more" in lines[0]
    assert len(res.stderr) < 2100


# -- 4. output placement ----------------------------------------------------------------------


def test_name_cannot_place_the_run_folder_outside_runs(tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    path = write(work, "name: ../../../x\nduration: 0.3\n" + TWO)
    code, _, lines, _ = cli("run", path)
    assert code == 0, lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]
    (folder,) = (work / "runs").iterdir()
    assert folder.name.startswith("x-") and json.loads((folder / "metrics.json").read_text())


@pytest.mark.parametrize(
    ("name", "folder"),
    [
        ("../../../x", "x"),
        ("..", "scenario"),
        (".hidden", "hidden"),
        ("a/b\\c", "a-b-c"),
        ("evasion 2", "evasion-2"),
        ("[/]", "scenario"),
        ("é" * 200, "e-" * 39 + "e"),
    ],
)
def test_folder_name(name, folder):
    assert folder_name(name) == folder
    assert len(folder_name(name)) <= 80


# -- the loader refuses what is no scenario data ----------------------------------------------


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x: !!binary AAAA", "a binary value"),
        ("x: 2024-01-01", "a timestamp value"),
        ("x: !!python/object:os.system ls", "could not determine a constructor"),
        ("x: " + "9" * 5000, "an integer of more than 4300 digits"),
        ("x: [1, 2", "line 2, column 1"),
    ],
)
def test_loader_refuses(text, message):
    with pytest.raises(ParamsError, match=message.replace("[", r"\[")):
        load_yaml(text, "doc")


# -- counts of a study ----------------------------------------------------------------------


def test_reproduce_seeds_beyond_the_bound_are_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "r"
    rejected("reproduce", "--seeds", "1001", "--out", str(out),
             match="--seeds = 1,001: must be from 1 to 1,000")  # fmt: skip
    rejected("reproduce", "--seeds", str(10**20), "--out", str(out), match="must be from 1 to")
    rejected("reproduce", "--only", "bogus", "--out", str(out),
             match="unknown experiment(s) ['bogus']")  # fmt: skip
    assert not out.exists()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"seeds": 2.5}, "--seeds = 2.5: expected a whole number of seeds"),
        ({"seeds": True}, "--seeds = True: expected a whole number of seeds"),
        ({"seeds": 5000}, "--seeds = 5,000: must be from 1 to 1,000"),
        ({"seeds": np.int64(5000)}, "--seeds = 5,000: must be from 1 to 1,000"),  # numpy's int
        ({"seeds": np.bool_(True)}, "--seeds = np.True_: expected a whole number of seeds"),
        ({"duration_scale": np.float64(2.0)}, "--duration-scale = np.float64(2.0): must be in"),
        ({"experiments": []}, "--only: an empty list of experiments; known: ['shock50'"),
        ({"experiments": "evasion"}, "experiments = 'evasion': expected a list"),
        ({"duration_scale": float("nan")}, "--duration-scale = nan: must be in (0, 1]"),
        ({"duration_scale": 0}, "--duration-scale = 0: must be in (0, 1]"),
    ],
)
def test_reproduce_refuses_bad_arguments_from_python_without_a_folder(tmp_path, kwargs, match):
    from shoal.studies.reproduce import reproduce

    with pytest.raises(ValueError, match=re.escape(match)):
        reproduce(tmp_path / "r", **kwargs)
    assert not (tmp_path / "r").exists()


def test_a_sweep_or_a_search_of_more_than_a_million_runs_is_refused(tmp_path):
    from shoal.studies.sweeps import SweepSpec
    from shoal.studies.sweeps.adversary import AdversarySpec
    from shoal.studies.sweeps.optimize import OptimizeSpec

    spec = write(tmp_path, "scenario: evasion\nseeds: 1000001\n", "big.yaml")
    rejected("sweep", spec, "--dry-run", "--out", str(tmp_path / "sw"),
             match="seeds = 1000001: Input should be less than or equal to 1000000")  # fmt: skip
    with pytest.raises(ValueError, match="expands to 1,000,100 runs: at most 1,000,000"):
        SweepSpec(scenario="evasion", seeds=10001,
                  vary=[{"path": "escape.k", "values": list(range(1, 101))}])  # fmt: skip
    search = {"scenario": "evasion", "budget": 1001, "seeds": 1000}
    with pytest.raises(ValueError, match="budget = 1,001 evaluations x seeds = 1,000 is "
                       "1,001,000 runs: at most 1,000,000"):  # fmt: skip
        OptimizeSpec(**search, parameters=[{"path": "escape.k", "low": 1, "high": 9}],
                     objective={"metric": "min_interferer_distance"})  # fmt: skip
    with pytest.raises(ValueError, match="1,001,000 runs: at most 1,000,000"):
        AdversarySpec(**search, held_out={"first": 10**6})
    OptimizeSpec(scenario="evasion", budget=1000, seeds=1000,
                 parameters=[{"path": "escape.k", "low": 1, "high": 9}],
                 objective={"metric": "min_interferer_distance"})  # fmt: skip


def test_more_workers_than_the_memory_holds_or_no_whole_number_are_refused(tmp_path):
    from shoal.sim.scenario import RUNTIME_BYTES, machine_memory
    from shoal.studies.sweeps import SweepSpec, sweep
    from shoal.studies.sweeps.execute import check_jobs

    most = int(machine_memory() // RUNTIME_BYTES)
    assert check_jobs(most) == most and check_jobs(1) == 1
    with pytest.raises(ParamsError, match=f"at most {most:,}$"):
        check_jobs(most + 1)
    assert check_jobs(10**6, cluster=False) == 10**6  # a scheduler's own workers
    assert type(check_jobs(np.int64(1))) is int  # a numpy whole number is one
    for bad, match in [(0, "--jobs 0: must be at least 1"), (True, "--jobs True: expected"),
                       (2.0, "--jobs 2.0: expected a whole number")]:  # fmt: skip
        with pytest.raises(ParamsError, match=re.escape(match)):
            check_jobs(bad)
    rejected("sweep", "speed-ratio", "--dry-run", "--jobs", "100000", "--out",
             str(tmp_path / "sw"), match="--jobs 100,000: 100,000 worker processes need about "
             "28,000 GB (280 MB each")  # fmt: skip
    rejected("optimize", "evasion-gains", "--jobs", "100000", "--out", str(tmp_path / "o"),
             match="--jobs 100,000: 100,000 worker processes")  # fmt: skip
    assert not (tmp_path / "o").exists()
    with pytest.raises(ParamsError, match="--jobs 0: must be at least 1"):  # once: every core
        sweep(SweepSpec(scenario="evasion"), tmp_path / "s0", jobs=0)
    assert not (tmp_path / "s0").exists()


def test_the_replica_api_refuses_what_is_no_list_of_scenarios_and_bad_job_counts():
    from shoal.sim.ensemble import run_ensemble
    from shoal.sim.simulate import run, run_replicas

    sc = load_scenario("evasion", ["duration=0.1"])
    for bad, match in [
        ([], "replicas: no scenarios given (expected at least one)"),  # once an IndexError
        (sc, "replicas: expected a list of scenarios, got one Scenario (use [it])"),
        ([sc, {"swarm": {}}], "replicas: scenario 1 is a dict, not a Scenario"),
        ((s for s in []), "replicas: no scenarios given"),  # a generator: once an IndexError
        ("evasion", "replicas: expected a list of scenarios, got a str"),
    ]:
        with pytest.raises(ParamsError, match=re.escape(match)):
            run_replicas(bad)
    assert len(run_replicas(s for s in [sc])) == 1  # any iterable of scenarios
    for bad in ([sc], {"swarm": {}}, "evasion"):  # once an AttributeError
        kind = type(bad).__name__
        with pytest.raises(ParamsError, match=f"run: expected a Scenario, got a {kind}"):
            run(bad)
    # a float was a TypeError, True one process, a million a million processes started
    for jobs, match in [
        (2.5, "--jobs 2.5: expected a whole number"),
        (True, "--jobs True: expected a whole number"),
        (10**6, "--jobs 1,000,000: 1,000,000 worker processes need about"),
    ]:
        with pytest.raises(ParamsError, match=re.escape(match)):
            run_ensemble([sc, sc], jobs=jobs)
