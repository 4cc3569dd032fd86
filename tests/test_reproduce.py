"""The paper's qualitative claims, on the shipped scenarios with fixed seeds.

Every number is computed from a run here; the thresholds are the paper's claims (or, where
shoal cannot match a published figure, the claim shoal does reproduce; docs/calibration.md
says which and why).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path
from scipy.spatial import distance_matrix

from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.studies.reproduce import EXPERIMENTS, between_share, derived_quantities, reproduce
from shoal.view.plots import load_run

#: the ideal sensor instead of the scenarios' UVDAR model
IDEAL = ["sensing.neighbors.uvdar=null", "sensing.interferers.uvdar=null"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper")
    out = {}
    for name in ("shock50", "shock50-planar", "no-evasion", "enlarged-detection", "evasion"):
        # the baselines' paper shapes hold with the ideal sensor; with UVDAR's errors the plain
        # baseline splits around the interferer (docs/calibration.md: reported as not matched)
        over = IDEAL if name in ("no-evasion", "enlarged-detection") else []
        sc = load_scenario(name, over)
        res = run(sc, root / name)
        out[name] = (
            sc,
            derived_quantities(
                root / name, res.metrics, sc.params.escape.d_e1, sc.params.neighbor_radius
            ),
            load_run(root / name),
        )
    return out


def test_shock50_planar_settles_near_the_published_spacing(runs):
    _, q, _ = runs["shock50-planar"]
    assert abs(q["nn_mean"] - 2.89) < 0.1
    assert 2.2 < q["nn_min"] < 2.89 < q["nn_max"] < 3.8
    assert q["max_groups"] == 1


def test_shock50_ball_spacing_is_tighter_than_published_and_above_ground(runs):
    # docs/calibration.md: in 3-D the same parameters pack the ball to 2.77 m mean spacing
    sc, q, data = runs["shock50"]
    assert abs(q["nn_mean"] - 2.89) < 0.15
    assert 2.2 < q["nn_min"] < q["nn_mean"] < q["nn_max"] < 3.46
    assert q["max_groups"] == 1
    assert q["min_altitude"] > sc.swarm.body_radius + 0.5
    assert np.ptp(data["positions"][0, :, 2]) > 5.0  # a ball, not a disc


@pytest.mark.parametrize("name", ["shock50", "shock50-planar"])
def test_shock50_one_hop_per_step_alarm_and_all_clear(runs, name):
    sc, q, data = runs[name]
    modes, pos = data["modes"], data["positions"]
    k0 = int(np.nonzero((modes == 1).any(axis=1))[0][0])
    origins = np.nonzero(modes[k0] == 1)[0]
    assert 1 <= len(origins) <= 2  # detected by the nearest agent(s) only
    adj = distance_matrix(pos[k0], pos[k0]) <= sc.radio.range
    np.fill_diagonal(adj, False)
    hops = shortest_path(adj.astype(float), unweighted=True)[origins].min(axis=0)
    # each agent is alarmed exactly as many steps after the detection as it is hops away
    first = np.array([np.nonzero(modes[:, j] != 0)[0][0] for j in range(modes.shape[1])])
    assert np.array_equal(first - k0, hops.astype(int))
    assert q["alarm_steps"] == int(hops.max()) == q["origin_hops"]
    assert q["alarm_steps_inclusive"] == q["alarm_steps"] + 1
    # and the all-clear spreads in the same number of steps (paper: 5 and 5)
    assert q["clear_steps"] in (q["alarm_steps"], q["alarm_steps"] + 1)
    assert q["clear_steps_inclusive"] == q["clear_steps"] + 1
    assert (modes[-1] == 0).all()


def test_no_evasion_flocks_around_the_interferer(runs):
    _, q, _ = runs["no-evasion"]
    _, e, _ = runs["evasion"]
    assert q["t_e"] is None and q["escaped"] == "no"
    assert 2.5 < q["settled_mean"] < 5.0  # paper: about 3 m
    assert q["min_agent_distance"] < e["min_agent_distance"]  # closer than with evasion
    assert q["t_ds"] > 1.0  # reacts late, as a static obstacle (paper 2.9 s)


def test_no_evasion_pair_is_as_far_apart_as_the_interferer_from_the_nearer(runs):
    # one separation law averaged over neighbour and interferer: the pushed UAV stops where
    # the two pushes balance, so the closest pair is about as far apart as the interferer
    # is from the nearer of the two (2.57 m and 2.60 m); paper: the pair comes to about 1 m
    _, q, _ = runs["no-evasion"]
    assert q["closest_pair_interferer"] == pytest.approx(q["min_agent_distance"], abs=0.15)
    assert q["min_agent_distance"] > 2.0


def test_closest_pair_and_the_interferer_at_that_step():
    from shoal.studies.reproduce import closest_pair

    pos = np.array(
        [
            [[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 5.0, 0.0]],
            [[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [0.0, 5.0, 0.0]],  # closest: agents 0-1
        ]
    )
    ipos = np.array([[[9.0, 9.0, 0.0]], [[1.5, 2.0, 0.0]]])
    pair, to_i = closest_pair(pos, ipos)
    assert pair == pytest.approx(1.5)
    assert to_i == pytest.approx(2.0)  # from agent 1, the nearer of the pair
    assert closest_pair(pos, ipos[:, :0]) == (pytest.approx(1.5), math.inf)


def test_enlarged_detection_keeps_farther_but_does_not_escape_and_splits(runs):
    _, q, _ = runs["enlarged-detection"]
    _, base, _ = runs["no-evasion"]
    assert q["settled_mean"] > base["settled_mean"]
    assert q["escaped"] == "no"
    assert q["between_share"] > 0  # the interferer cuts between UAVs
    assert q["max_agent_distance"] > base["max_agent_distance"]
    # the reaction starts at the detection range, 24 m: before the interferer is within
    # d_E1, so t_ds < 0 (paper 1.872 s; docs/calibration.md), and well before no-evasion's
    assert q["t_d"] < q["t_s"] and q["t_d"] < base["t_d"] - 5.0


def test_evasion_escapes_compactly(runs):
    sc, q, data = runs["evasion"]
    assert q["max_groups"] == 1
    assert q["min_interferer_distance"] > 5.0
    assert q["min_agent_distance"] > 2.0 and q["collisions"] == 0
    assert q["t_ed"] <= 0.152 + 1e-9 and q["t_ds"] <= 0.9
    # once the interferer stops, the swarm-interferer distance grows past d_E1
    t = data["times"]
    d = np.linalg.norm(data["positions"] - data["interferers"][:, :1], axis=2).min(axis=1)
    assert d[t > t[-1] - 10].min() > sc.params.escape.d_e1


def test_between_share_geometry():
    pos = np.array([[[0.0, 0, 0], [4.0, 0, 0]]] * 2)
    ipos = np.array([[[2.0, 0.5, 0]], [[2.0, 5.0, 0]]])
    assert between_share(pos, ipos, reach=8.0) == 0.5
    assert between_share(pos, ipos, reach=3.0) == 0.0  # the pair is not linked


@pytest.mark.slow
def test_reproduce_end_to_end_small(tmp_path):
    path = reproduce(tmp_path, seeds=2, duration_scale=0.15, log=lambda s: None)
    assert path == tmp_path / "report.md"
    text = path.read_text()
    assert (tmp_path / "report.html").read_text().startswith("<!doctype html>")
    for exp in EXPERIMENTS:
        assert exp.title in text
        assert (tmp_path / exp.key / "positions.png").exists()
        assert (tmp_path / exp.key / "seed-1" / "metrics.json").exists()
        assert (tmp_path / exp.key / "animation.gif").stat().st_size > 0
    assert "data:image/gif;base64," in (tmp_path / "report.html").read_text()
    assert "Timing table" in text and "| evasion | paper | 20.700 |" in text
    # every judged claim has a verdict in the summary table, and the count adds up
    judged = [line for line in text.splitlines() if "matched**" in line]
    assert judged and all(line.startswith("| ") for line in judged)
    assert "judged claims matched" in text
    # a re-run resumes: the finished runs are reused, not recomputed
    calls = []
    reproduce(tmp_path, seeds=2, duration_scale=0.15, log=calls.append)
    assert not [c for c in calls if c.startswith("running")]


def test_reproduce_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="seeds"):
        reproduce(tmp_path, seeds=0)
    with pytest.raises(ValueError, match="unknown experiment"):
        reproduce(tmp_path, experiments=["nope"])
    with pytest.raises(ValueError, match="unknown sensing 'raw'"):
        reproduce(tmp_path, sensing="raw")


def test_a_sensing_variant_adds_its_overrides_to_the_uvdar_experiments_only():
    from shoal.studies.reproduce import SENSING, UVDAR_EXPERIMENTS, with_sensing

    for exp in EXPERIMENTS:
        got = with_sensing(exp, "filtered")
        if exp.key in UVDAR_EXPERIMENTS:
            assert got.overrides == [*exp.overrides, *SENSING["filtered"].overrides]
            sc = load_scenario(got.scenario, got.overrides)
            assert sc.sensing.interferers.uvdar.filter is not None
            assert sc.sensing.neighbors.uvdar.filter is not None
        else:
            assert got == exp
        # the checks (tolerances, bounds) are the shipped ones whatever the variant
        assert [c.check for c in got.claims] == [c.check for c in exp.claims]
    assert with_sensing(EXPERIMENTS[0], "uvdar") == EXPERIMENTS[0]
    evasion = with_sensing(next(e for e in EXPERIMENTS if e.key == "evasion"), "calibrated")
    errors = load_scenario(evasion.scenario, evasion.overrides).sensing.interferers.uvdar.errors
    assert errors.range_fraction == pytest.approx(0.1 / 5**0.5, abs=1e-4)
    assert errors.bearing_std == pytest.approx(0.012 / 5**0.5, abs=1e-4)


def test_the_cli_refuses_an_unknown_sensing_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from shoal.cli import app

    result = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path), "--sensing", "raw"])
    assert result.exit_code == 2
    assert "unknown sensing 'raw'" in result.output and "Traceback" not in result.output
    assert not list(tmp_path.glob("*/seed-*"))  # nothing was run


def test_the_calibrated_variant_recalibrates_only_the_enlarged_baselines_own_set():
    from shoal.studies.reproduce import SENSING, with_sensing

    sets = {}
    for exp in EXPERIMENTS:
        got = with_sensing(exp, "calibrated")
        sc = load_scenario(got.scenario, got.overrides)
        sets[exp.key] = sc.controller.obstacle_separation
        if sc.sensing.neighbors.uvdar is not None:
            assert sc.sensing.neighbors.uvdar.bearing_only
            assert sc.sensing.interferers.uvdar.bearing_only
            assert sc.sensing.neighbors.uvdar.filter.match_level
            assert sc.sensing.interferers.uvdar.filter.match_level
    shipped = load_scenario("enlarged-detection").controller.obstacle_separation
    assert (shipped.d_max, shipped.k1) == (23.0, 0.0005)  # the shipped scenario keeps its set
    # under calibrated the set reaches l + d_max = 4.7 m, the interferer's distance when the
    # paper's swarm first reacted (8 m - 1.77 m/s x 1.872 s), with the agents' own shape
    got = sets["enlarged-detection"]
    params = load_scenario("enlarged-detection").params
    agents = params.separation
    assert got.d_max + params.safety_distance == pytest.approx(8.0 - 1.77 * 1.872, abs=0.05)
    assert got.d_s / got.d_max == pytest.approx(agents.d_s / agents.d_max, abs=0.01)
    assert got.k1 == agents.k1
    assert got.k2 == pytest.approx(4 * got.k1 * (got.d_max - got.d_s) * got.d_s**1.5, rel=1e-3)
    assert all(v is None for k, v in sets.items() if k != "enlarged-detection")
    overrides = SENSING["calibrated"].experiment_overrides
    assert set(overrides) == {"enlarged-detection", "real-flight"}
    # the real flight's own override is the chase's end (the paper's 176 s from the first
    # detection), not a swarm parameter
    assert [o.split("=")[0] for o in overrides["real-flight"]] == ["interferers.0.stop_time"]
    flight = next(e for e in EXPERIMENTS if e.key == "real-flight")
    got = load_scenario(flight.scenario, with_sensing(flight, "calibrated").overrides)
    shipped = load_scenario(flight.scenario, flight.overrides)
    assert got.params == shipped.params and got.swarm == shipped.swarm
    assert got.interferers[0].stop_time == pytest.approx(shipped.interferers[0].stop_time + 1.0)


def test_the_calibrated_enlarged_baseline_first_reacts_where_its_obstacle_set_begins(tmp_path):
    """Under ``calibrated`` the enlarged baseline reacts when the interferer enters its
    obstacle set's reach (4.7 m), long after the 24 m detection: t_d follows t_s by about the
    paper's 1.872 s, where the shipped set's 24 m reach makes t_d precede t_s."""
    from shoal.studies.reproduce import with_sensing

    exp = with_sensing(next(e for e in EXPERIMENTS if e.key == "enlarged-detection"), "calibrated")
    sc = load_scenario(exp.scenario, [*exp.overrides, "seed=0", "duration=24"])
    metrics = run(sc, tmp_path / "run").metrics
    data = load_run(tmp_path / "run")
    t, pos, ipos = data["times"], data["positions"], data["interferers"]
    nearest = np.linalg.norm(pos - ipos[:, :1], axis=2).min(axis=1)
    at_d = nearest[np.argmin(abs(t - metrics["t_d"]))]
    reach = sc.params.safety_distance + sc.controller.obstacle_separation.d_max
    assert sc.sensing.interferers.range == 24.0  # still detected at twice the range
    # the filtered estimate trails the approaching interferer: the true distance is a little
    # inside the reach when the estimate enters it
    assert reach - 0.6 < at_d < reach + 0.2
    assert 1.372 < metrics["t_ds"] < 2.372


def test_reproduce_judges_the_calibrated_variant_unless_told_otherwise(tmp_path, monkeypatch):
    import inspect

    from typer.testing import CliRunner

    import shoal.studies.reproduce as rep
    from shoal.cli import app

    assert inspect.signature(rep.reproduce).parameters["sensing"].default == "calibrated"
    got = []
    monkeypatch.setattr(rep, "reproduce", lambda out, **kw: got.append(kw["sensing"]))
    for flags, variant in (([], "calibrated"), (["--sensing", "uvdar"], "uvdar")):
        result = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path), *flags])
        assert result.exit_code == 0, result.output
        assert got.pop() == variant
    # uvdar is the raw readings of the shipped scenario files: no filter stage added
    for exp in EXPERIMENTS:
        raw = rep.with_sensing(exp, "uvdar")
        assert raw == exp
        if exp.key in rep.UVDAR_EXPERIMENTS:
            sc = load_scenario(raw.scenario, raw.overrides)
            assert sc.sensing.interferers.uvdar.filter is None
            calibrated = rep.with_sensing(exp, "calibrated")
            sc = load_scenario(calibrated.scenario, calibrated.overrides)
            assert sc.sensing.interferers.uvdar.filter.match_level
def _cut_at(monkeypatch, step: int) -> None:
    """Interrupt the next run after the step ``step`` (as a Ctrl-C between two steps)."""
    from shoal.sim.simulate import Simulation

    original = Simulation.step

    def step_then_stop(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        if self.step_index == step:
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(Simulation, "step", step_then_stop)


@pytest.mark.slow  # several runs, each a reproduction experiment
def test_an_interrupted_reproduction_resumes_and_refuses_other_settings(tmp_path, monkeypatch):
    """Re-run after a stop: the run under way goes on from its checkpoint, and the report is
    an uninterrupted reproduction's; other settings into the folder are refused, not mixed."""
    small = {"seeds": 1, "duration_scale": 0.05, "experiments": ["no-evasion"]}
    whole = reproduce(tmp_path / "whole", log=lambda s: None, **small)
    with monkeypatch.context() as patched, pytest.raises(KeyboardInterrupt):
        _cut_at(patched, 20)
        reproduce(tmp_path / "cut", log=lambda s: None, **small)
    seed0 = tmp_path / "cut" / "no-evasion" / "seed-0"
    assert (seed0 / "checkpoint.pkl").exists() and not (tmp_path / "cut" / "report.md").exists()
    said: list[str] = []
    cut = reproduce(tmp_path / "cut", log=said.append, **small)
    assert "resuming no-evasion seed 0 ..." in said
    assert cut.read_text() == whole.read_text()
    from shoal.sim.recording import TABLES, read_table

    for name in TABLES:
        a, b = read_table(seed0, name), read_table(tmp_path / "whole" / seed0.relative_to(
            tmp_path / "cut"), name)  # fmt: skip
        assert a.schema == b.schema and a.num_rows == b.num_rows, name
        for col in a.column_names:
            x, y = a.column(col).to_numpy(), b.column(col).to_numpy()
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (name, col)
    # another --duration-scale into the same folder: refused, nothing rewritten
    before = {p: p.read_bytes() for p in (tmp_path / "cut").rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match="another --duration-scale or --sensing"):
        reproduce(tmp_path / "cut", log=lambda s: None, **{**small, "duration_scale": 0.04})
    assert {p: p.read_bytes() for p in (tmp_path / "cut").rglob("*") if p.is_file()} == before


@pytest.mark.slow  # several runs, each a reproduction experiment
def test_a_signal_while_a_run_writes_its_end_stops_the_reproduction_after_it(
    tmp_path, monkeypatch
):
    """Ctrl-C while a run writes its end: that run is kept complete, and the reproduction
    stops there (the signal is not lost with the run's deferred write)."""
    import os
    import signal

    import shoal.sim.simulate as simulate
    from shoal.sim.runs import run_status

    real, sent = simulate._finish, []

    def finish(sc, sim, out, status, *args, **kw):
        if status == "complete" and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)
        return real(sc, sim, out, status, *args, **kw)

    small = {"seeds": 2, "duration_scale": 0.05, "experiments": ["no-evasion"]}
    with monkeypatch.context() as patched, pytest.raises(KeyboardInterrupt):
        patched.setattr(simulate, "_finish", finish)
        reproduce(tmp_path, log=lambda s: None, **small)
    assert run_status(tmp_path / "no-evasion" / "seed-0")["status"] == "complete"
    assert not (tmp_path / "no-evasion" / "seed-1").exists()
    said: list[str] = []
    reproduce(tmp_path, log=said.append, **small)  # the same command goes on
    assert [s for s in said if s.startswith("running")] == ["running no-evasion seed 1 ..."]


def test_a_report_of_shortened_runs_says_so_before_its_verdicts(tmp_path):
    import shoal.studies.reproduce as rep

    chosen = [e for e in EXPERIMENTS if e.key == "no-evasion"]
    empty = {"no-evasion": []}
    full = rep._report(chosen, empty, empty, tmp_path, 1)
    cut = rep._report(chosen, empty, empty, tmp_path, 1, duration_scale=0.05)
    assert "Shortened runs" not in full
    line = "**Shortened runs: each run lasts 0.05 of its experiment's duration and settle phase"
    assert cut.index(line) < cut.index("judged claims matched")


def test_a_shortened_runs_unexplained_miss_names_the_shortening():
    """A claim missed on shortened runs with no known reason at full length (the real flight's
    176 s chase, halved) says that the shortening may be the cause; a full-length miss says
    no known cause, and a miss with a known reason keeps it."""
    import shoal.studies.reproduce as rep

    chosen = [e for e in EXPERIMENTS if e.key == "real-flight"]
    rows = {"real-flight": [{"chase_seconds": 98.0}, {"chase_seconds": 98.1}]}
    verdict = {
        scale: next(v for c, _, v in rep.verdicts(chosen, rows, scale)["real-flight"]
                    if c.key == "chase_seconds")
        for scale in (1.0, 0.5)
    }  # fmt: skip
    assert verdict[1.0].text == "not matched (mean within 1 of 176): no known cause"
    assert verdict[0.5].matched is False and verdict[0.5].text == (
        "not matched (mean within 1 of 176): no known cause at full length; these runs last "
        "0.5 of the experiment's (`--duration-scale 0.5`), which may be the cause"
    )
    known = [e for e in EXPERIMENTS if e.key == "no-evasion"]
    why = next(c for c in known[0].claims if c.why and c.check is not None)
    (kept,) = [v for c, _, v in rep.verdicts(known, {"no-evasion": [{}]}, 0.5)["no-evasion"]
               if c is why]  # fmt: skip
    assert kept.matched is False and kept.text.endswith(f"): {why.why}")
