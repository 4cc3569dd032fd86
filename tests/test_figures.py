"""Figures ready for a paper (issue 26): formats, dpi, width and the paper style; the modes
figure as bands that survive any flicker; distinct summary lines; snapshots of the spread,
not of a lull; tight margins; the sweep report's lines and tables."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("matplotlib")

import shoal.view.plots as plots
from shoal.cli import app
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.view.plots import FigureStyle, mode_bands, shock_snapshots

runner = CliRunner()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fig") / "evasion"
    run(load_scenario("evasion", ["duration=22"]), folder)
    return folder


def _png_size(path):
    from PIL import Image

    with Image.open(path) as im:
        return im.size


@pytest.mark.slow  # over 10 s on a quiet machine
def test_plot_writes_pdf_svg_and_png_at_the_dpi_and_width_asked(small_run, tmp_path):
    res = runner.invoke(app, ["plot", str(small_run), "--out", str(tmp_path / "pdf"),
                              "--format", "pdf"])  # fmt: skip
    assert res.exit_code == 0, res.output
    pdfs = sorted((tmp_path / "pdf").glob("*.pdf"))
    assert {p.stem for p in pdfs} >= {"positions", "agent_distance", "modes", "shock_alarm"}
    assert all(p.read_bytes().startswith(b"%PDF") for p in pdfs)
    assert not list((tmp_path / "pdf").glob("*.png"))
    res = runner.invoke(app, ["plot", str(small_run), "--out", str(tmp_path / "svg"),
                              "--format", "svg"])  # fmt: skip
    assert res.exit_code == 0
    assert "<svg" in (tmp_path / "svg" / "modes.svg").read_text()
    for dpi in (60, 120):
        out = tmp_path / f"png{dpi}"
        assert runner.invoke(app, ["plot", str(small_run), "--out", str(out), "--dpi",
                                   str(dpi)]).exit_code == 0  # fmt: skip
    w60, w120 = (
        _png_size(tmp_path / "png60" / "modes.png")[0],
        _png_size(tmp_path / "png120" / "modes.png")[0],
    )
    assert w120 == pytest.approx(2 * w60, rel=0.05)
    out = tmp_path / "paper"
    res = runner.invoke(app, ["plot", str(small_run), "--out", str(out), "--style", "paper",
                              "--dpi", "100"])  # fmt: skip
    assert res.exit_code == 0
    # one column of a two-column paper: 3.5 in; the shock figure: the text width, 7.16 in
    assert 320 <= _png_size(out / "agent_distance.png")[0] <= 360
    assert 650 <= _png_size(out / "shock_alarm.png")[0] <= 720
    out = tmp_path / "wide"
    assert runner.invoke(app, ["plot", str(small_run), "--out", str(out), "--width", "5",
                               "--dpi", "100"]).exit_code == 0  # fmt: skip
    assert 450 <= _png_size(out / "modes.png")[0] <= 550  # tight margins: about the width


@pytest.mark.parametrize(
    ("flag", "value", "expected"),
    [("--format", "jpeg", "--format jpeg: one of png, pdf, svg"),
     ("--dpi", "5", "--dpi = 5: must be from 20 to 1200"),
     ("--style", "poster", "--style poster: screen or paper")],
)  # fmt: skip
def test_bad_figure_options_are_one_line(small_run, tmp_path, flag, value, expected):
    res = runner.invoke(app, ["plot", str(small_run), "--out", str(tmp_path), flag, value])
    assert res.exit_code == 2 and expected in res.output
    assert not list(tmp_path.iterdir())


def test_a_flickering_mode_is_a_share_of_the_band_not_a_solid_block():
    k = 2000
    modes = np.zeros((k, 3), np.int8)
    modes[500:1500, 0] = np.where(np.arange(1000) % 2, 1, 2)  # Active, Passive, Active, ...
    modes[500:1500, 1] = 2
    share, edges, order = mode_bands(modes, bins=200)
    assert share.shape == (3, 3, 200) and np.allclose(share.sum(axis=0), 1.0)
    inside = (edges[:-1] >= 500) & (edges[1:] <= 1500)
    assert np.allclose(share[1, 0, inside], 0.5) and np.allclose(share[2, 0, inside], 0.5)
    assert np.allclose(share[2, 1, inside], 1.0) and np.allclose(share[0, 2], 1.0)
    assert list(order) == [0, 1, 2]


def test_many_agents_are_banded_in_groups_by_their_first_alarm():
    rng = np.random.default_rng(0)
    k, n = 300, 1000
    first = rng.integers(50, 250, n)
    modes = (np.arange(k)[:, None] >= first[None, :]).astype(np.int8) * 2
    share, _, order = mode_bands(modes)
    assert share.shape[1] == plots.MODE_ROWS
    assert np.all(np.diff(first[order]) >= 0)
    alarmed = (1 - share[0]).sum(axis=1)  # earlier groups are alarmed longer
    assert np.all(np.diff(alarmed) <= 1e-9)


def _run_dict(modes, pos=None):
    k, n = modes.shape
    if pos is None:
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        disc = np.stack([6 * np.cos(ang), 6 * np.sin(ang), np.full(n, 3.0)], axis=1)
        pos = np.broadcast_to(disc, (k, n, 3)).copy()
    return {
        "times": np.arange(k) * 0.1,
        "positions": pos,
        "modes": modes,
        "interferers": np.broadcast_to(np.array([[[-15.0, 0.0, 3.0]]]), (k, 1, 3)).copy(),
        "obstacles": None,
    }


def test_the_alarm_snapshots_show_the_spread_not_the_lull_between():
    # the forest's pattern: an alarm that dies out (a pole hid the interferer), then spreads
    k, n = 60, 10
    modes = np.zeros((k, n), np.int8)
    modes[10, 0] = 1
    modes[11, :7] = 2
    modes[11, 0] = 1
    modes[30:, :] = 2
    modes[30:, 0] = 1
    frames = shock_snapshots(_run_dict(modes))["alarm"]
    assert frames[0] == 10 and frames[-1] == 30
    assert all((modes[f] != 0).any() for f in frames), frames


def test_a_fast_spread_still_gets_four_snapshots():
    k, n = 20, 9
    modes = np.zeros((k, n), np.int8)
    for step, count in ((5, 1), (6, 3), (7, 6), (8, 9)):
        modes[step:, :count] = 2
        modes[step:, 0] = 1
    assert shock_snapshots(_run_dict(modes))["alarm"] == [5, 6, 7, 8]


def _captured(monkeypatch):
    figs = []
    real = plots._save

    def save(plt, fig, path, style):
        figs.append(fig)
        real(plt, fig, path, style)

    monkeypatch.setattr(plots, "_save", save)
    return figs


@pytest.mark.parametrize("n", [3, 8, 30])
def test_summary_lines_have_styles_of_their_own_and_pairs_are_no_spaghetti(
    monkeypatch, tmp_path, n
):
    rng = np.random.default_rng(1)
    k = 50
    pos = rng.normal(0, 5, (k, n, 3))
    figs = _captured(monkeypatch)
    plt = plots._mpl()
    th = {"body_radius": 0.3, "d_e1": 8.0, "d_e2": 4.0}
    plots._agent_distance(plt, _run_dict(np.zeros((k, n), np.int8), pos), th, "t",
                          tmp_path / "a.png", FigureStyle())  # fmt: skip
    ax = figs[-1].axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    lo, mean = lines["minimum"], lines["mean"]
    assert lo.get_color() == mean.get_color() == "black"
    assert lo.get_linestyle() != mean.get_linestyle()
    others = [ln for lab, ln in lines.items() if lab not in ("minimum", "mean")]
    assert all(ln.get_color() != "black" for ln in others)
    pair_lines = [ln for ln in ax.get_lines() if ln.get_label().startswith(("UAV", "_child"))]
    assert len(pair_lines) == (3 if n == 3 else 0)  # a band beyond 4 agents


def _blank(path) -> tuple[float, float]:
    """Shares of the image's pixel rows and columns that are white from end to end (blank
    margins, and blank bands between title, panels and legend)."""
    from PIL import Image

    with Image.open(path) as im:
        ink = np.asarray(im.convert("L")) < 250
    return 1 - ink.any(axis=1).mean(), 1 - ink.any(axis=0).mean()


@pytest.mark.parametrize("paper", [False, True])
def test_shock_figures_have_no_blank_margins(tmp_path, paper):
    k, n = 20, 12
    modes = np.zeros((k, n), np.int8)
    modes[5:, 0] = 1
    modes[7:, 1:] = 2
    plt = plots._mpl()
    style = FigureStyle(paper=paper)
    run = _run_dict(modes)
    run["positions"][..., 0] *= 3  # a wide, flat group: the case that left blank bands
    with plt.rc_context(style.rc()):
        plots._shock(plt, run, shock_snapshots(run)["alarm"], "alarm", None if paper else "t",
                     tmp_path / "s.png", style)  # fmt: skip
    rows, cols = _blank(tmp_path / "s.png")
    assert rows < 0.2 and cols < 0.1  # rows: 0.39 in the forest's figure before


# -- the sweep report -----------------------------------------------------------------------


def test_rate_lines_are_set_apart_and_styled_apart():
    from shoal.studies.sweeps.analysis import LINE_STYLES, dodge

    xs = [0.5, 0.7, 0.9]
    shifts = [dodge(xs, 3, j) for j in range(3)]
    assert len(set(shifts)) == 3 and max(abs(s) for s in shifts) < 0.2 * 0.2
    assert len(set(LINE_STYLES[:3])) == 3
    assert len({m for m, _ in LINE_STYLES[:3]}) == 3


def test_the_report_tables_have_units_and_round_alike(tmp_path):
    from shoal.studies.sweeps import SweepSpec, sweep
    from shoal.studies.sweeps.analysis import decimals, write_report

    assert decimals([2.897, 2.97, 0.3127]) == 2
    assert decimals([123.4, 0.01]) == 0 and decimals([0.004]) == 5
    spec = SweepSpec.model_validate(
        {"name": "t", "scenario": "evasion", "set": ["duration=3"], "seeds": 2,
         "vary": [{"path": "escape.k", "values": [12, 16]}]}
    )  # fmt: skip
    store = sweep(spec, tmp_path / "sw", jobs=1)
    text = write_report(store.folder).read_text()
    section = text.split("### min_interferer_distance against escape.k")[1].split("###")[0]
    assert "| mean [m] | 95 % interval [m] |" in section
    numbers = re.findall(r"-?\d+\.\d+", section)
    assert numbers and len({len(x.split(".")[1]) for x in numbers}) == 1, numbers
    rates = text.split("### Rates against escape.k")[1]
    assert "share [-]" in rates


def test_the_gallery_shows_every_figure_kind_at_3_50_and_1000_agents():
    from pathlib import Path

    docs = Path(__file__).parents[1] / "docs"
    text = (docs / "visualisation.md").read_text()
    shown = re.findall(r"\]\((figures/gallery/n(\d+)/(\w+)\.png)\)", text)
    pairs = {(int(n), name) for _, n, name in shown}
    assert pairs == {(n, name) for n in (3, 50, 1000) for name in plots.FIGURES}
    files = [docs / path for path, _, _ in shown]
    assert all(f.is_file() for f in files)
    assert sum(f.stat().st_size for f in files) < 3e6  # small enough for the repository
    assert "scripts/gallery.py" in text


@pytest.mark.slow  # a whole run and its figures
def test_the_figures_of_a_stopped_run_say_how_far_it_went(tmp_path, monkeypatch):
    """A run stopped early is drawn as what it recorded, and says so: a line from shoal plot
    and every figure's title; a complete run's say nothing of the kind."""

    def stop_at_33(k: int, n: int) -> None:
        if k == 33:
            raise KeyboardInterrupt

    small = ["duration=6", "record.chunk_steps=7"]
    with pytest.raises(KeyboardInterrupt):
        run(load_scenario("evasion", small), tmp_path / "cut", progress=stop_at_33)
    run(load_scenario("evasion", small), tmp_path / "whole")
    titles: list[str | None] = []
    original = plots._set_title

    def keep(ax, title, text):
        titles.append(title)
        return original(ax, title, text)

    monkeypatch.setattr(plots, "_set_title", keep)
    res = runner.invoke(app, ["plot", str(tmp_path / "cut")])
    assert res.exit_code == 0, res.output
    note = "interrupted, 33 of 60 steps"
    assert f"not a complete run ({note}); the figures show what it recorded" in res.output
    assert titles and all(t == f"evasion ({note})" for t in titles), titles
    titles.clear()
    res = runner.invoke(app, ["plot", str(tmp_path / "whole")])
    assert res.exit_code == 0 and "not a complete run" not in res.output, res.output
    assert titles and set(titles) == {"evasion"}
    # a killed run (metrics.json says running, its process gone)
    meta = tmp_path / "cut" / "metrics.json"
    doc = json.loads(meta.read_text())
    meta.write_text(json.dumps({**doc, "status": "running", "pid": 2**31 - 1}))
    from shoal.sim.runs import stop_note

    assert stop_note(tmp_path / "cut") == "killed, 33 of 60 steps"
    assert stop_note(tmp_path / "whole") is None
