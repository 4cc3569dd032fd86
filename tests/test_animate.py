"""``shoal animate``: the frames show what was recorded, where it was, in the mode's colour;
the videos have the frames asked for."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from shoal.cli import app
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from shoal.view.animate import (
    INTERFERER_RGB,
    MODE_RGB,
    animate_run,
    render_frames,
)
from shoal.view.plots import load_run

pytest.importorskip("imageio_ffmpeg")
pytest.importorskip("PIL")

runner = CliRunner()


@pytest.fixture(scope="module")
def evasion_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("anim") / "evasion"
    run(load_scenario("evasion", ["duration=22"]), folder)
    return folder


def _synthetic(k=11, dt=0.1):
    """Two agents 10 m apart (agent 1 Active from step 5), one interferer far away."""
    times = np.arange(k) * dt
    pos = np.zeros((k, 2, 3))
    pos[:, 1, 0] = 10.0
    pos[:, :, 2] = 3.0
    modes = np.zeros((k, 2), dtype=np.int8)
    modes[5:, 1] = 1
    ipos = np.zeros((k, 1, 3))
    ipos[:, 0] = (200.0, 0.0, 3.0)  # far outside the view: an edge marker
    return {"times": times, "positions": pos, "modes": modes, "interferers": ipos}


def _colour_at(frame, view, point):
    col, row = view.pixels(np.asarray(point, dtype=float)[None])
    return tuple(int(c) for c in frame[row[0], col[0]])


def test_agents_are_drawn_where_they_are_in_their_modes_colour():
    run_ = _synthetic()
    renderer, times, steps = render_frames(run_, fps=10, width=400, trail=0.0)
    top = renderer.views[0]
    before = renderer.frame(int(steps[2]), float(times[2]))
    after = renderer.frame(int(steps[8]), float(times[8]))
    assert _colour_at(before, top, (0, 0, 3)) == tuple(MODE_RGB[0])
    assert _colour_at(before, top, (10, 0, 3)) == tuple(MODE_RGB[0])
    assert _colour_at(after, top, (10, 0, 3)) == tuple(MODE_RGB[1])  # turned Active
    assert _colour_at(after, top, (5, 0, 3)) != tuple(MODE_RGB[1])  # nothing between them
    # the interferer is 190 m beyond the view's right edge: a red marker on that edge
    right = after[top.top : top.top + top.h, top.left + top.w - 16 : top.left + top.w]
    assert (np.all(right == INTERFERER_RGB, axis=-1)).any()
    left = after[top.top : top.top + top.h, top.left : top.left + 16]
    assert not (np.all(left == INTERFERER_RGB, axis=-1)).any()


def test_an_interferer_inside_the_view_is_drawn_at_its_position():
    run_ = _synthetic()
    run_["interferers"][:, 0] = (5.0, 4.0, 3.0)
    renderer, times, steps = render_frames(run_, fps=10, width=400, trail=0.0, focus=50.0)
    frame = renderer.frame(int(steps[3]), float(times[3]))
    assert _colour_at(frame, renderer.views[0], (5, 4, 3)) == tuple(INTERFERER_RGB)


def test_a_3d_group_gets_a_side_view_at_the_same_scale():
    run_ = _synthetic()
    run_["positions"][:, 1, 2] = 9.0  # 6 m above the other
    renderer, times, steps = render_frames(run_, fps=10, width=400, trail=0.0)
    assert len(renderer.views) == 2
    top, side = renderer.views
    assert side.scale == top.scale and side.b == 2
    frame = renderer.frame(int(steps[8]), float(times[8]))
    assert _colour_at(frame, side, (10, 0, 9)) == tuple(MODE_RGB[1])
    assert _colour_at(frame, side, (0, 0, 3)) == tuple(MODE_RGB[0])
    flat = _synthetic()
    assert len(render_frames(flat, fps=10, width=400)[0].views) == 1


def test_density_style_keeps_the_active_agents_on_top():
    run_ = _synthetic()
    renderer, times, steps = render_frames(run_, fps=10, width=400, style="density")
    frame = renderer.frame(int(steps[8]), float(times[8]))
    top = renderer.views[0]
    assert _colour_at(frame, top, (10, 0, 3)) == tuple(MODE_RGB[1])
    normal = _colour_at(frame, top, (0, 0, 3))
    assert normal != tuple(MODE_RGB[0])  # the Normal agent is a density cell, not a dot
    assert normal != (250, 250, 250)  # ... but drawn
    assert normal[2] > normal[0]  # blue: a Normal cell
    run_["modes"][:, 0] = 2  # agent 0 Passive: its cell turns grey
    renderer, times, steps = render_frames(run_, fps=10, width=400, style="density")
    passive = _colour_at(renderer.frame(int(steps[8]), float(times[8])), top, (0, 0, 3))
    assert passive[0] == passive[1] == passive[2] < 250


def test_frame_times_follow_fps_speed_and_span():
    run_ = _synthetic(k=101)  # 0 to 10 s
    _, times, steps = render_frames(run_, fps=10, speed=2.0, t_from=2.0, t_to=6.0)
    # 4 s of run at 2 s per second of video: 2 s of video, 10 frames a second, both ends
    assert len(times) == 21
    np.testing.assert_allclose(times, np.linspace(2.0, 6.0, 21))
    np.testing.assert_array_equal(steps, np.round(times * 10).astype(int))
    with pytest.raises(ValueError, match="outside the run"):
        render_frames(run_, fps=10, t_from=20.0)
    with pytest.raises(ValueError, match="before --from"):
        render_frames(run_, fps=10, t_from=5.0, t_to=1.0)
    with pytest.raises(ValueError, match="style"):
        render_frames(run_, fps=10, style="blobs")


def test_mp4_and_gif_of_a_run_have_the_frames_asked_for(evasion_run, tmp_path):
    import imageio.v2 as iio

    mp4 = animate_run(evasion_run, tmp_path / "a.mp4", fps=10, t_from=15.0, t_to=20.0)
    gif = animate_run(evasion_run, tmp_path / "a.gif", fps=5, speed=2.0)
    # 5 s at 10 fps; 0 to 21.9 s every 0.4 s of the run (5 fps at 2 s per second)
    assert mp4.frames == 51 and gif.frames == 55
    reader = iio.get_reader(mp4.path)
    frames = [f for f in reader]
    assert len(frames) == 51
    assert frames[0].shape == (mp4.height, mp4.width, 3)
    gif_frames = iio.mimread(gif.path)
    assert len(gif_frames) == 55
    # the evasion run alarms at 17 s: the last MP4 frame (20 s) shows Active or Passive agents
    data = load_run(evasion_run)
    k = int(np.searchsorted(data["times"], 20.0 - 1e-9))
    assert (data["modes"][k] != 0).any()
    last = frames[-1].astype(int)
    orange = np.abs(last - MODE_RGB[1].astype(int)).sum(axis=-1) < 60
    dark = np.abs(last - MODE_RGB[2].astype(int)).sum(axis=-1) < 40
    first = frames[0].astype(int)
    assert orange.sum() + dark.sum() > (
        (np.abs(first - MODE_RGB[1].astype(int)).sum(axis=-1) < 60).sum()
        + (np.abs(first - MODE_RGB[2].astype(int)).sum(axis=-1) < 40).sum()
    )


def test_cli_animate_writes_the_file_and_refuses_bad_input(evasion_run, tmp_path):
    out = tmp_path / "e.gif"
    res = runner.invoke(app, ["animate", str(evasion_run), "--out", str(out), "--to", "3"])
    assert res.exit_code == 0, res.output
    assert out.is_file() and "wrote" in res.output
    res = runner.invoke(app, ["animate", str(evasion_run), "--out", str(tmp_path / "e.avi")])
    assert res.exit_code == 2 and "must end in .mp4 or .gif" in res.output
    res = runner.invoke(app, ["animate", str(tmp_path / "nothing"), "--out", str(out)])
    assert res.exit_code == 2 and "not a folder" in res.output
    res = runner.invoke(app, ["animate", str(evasion_run), "--from", "100"])
    assert res.exit_code == 2 and "outside the run" in res.output


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="Linux: /proc takes no new file")
def test_a_video_that_cannot_be_written_is_named_in_one_line(evasion_run):
    """An unwritable place is named before any frame is drawn (not ffmpeg's broken pipe)."""
    res = runner.invoke(app, ["animate", str(evasion_run), "--out", "/proc/e.mp4", "--to", "1"])
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert res.exit_code == 2 and "FFMPEG" not in res.output, res.output
    assert lines[-1].startswith("error: ") and re.search(r"/proc/\.e\.mp4\.\w+\.tmp", lines[-1])


def test_two_animations_of_one_file_at_once_never_mix(evasion_run, tmp_path, monkeypatch):
    """A second animation of the same file that starts and ends while the first writes:
    each writes under a name of its own, so both succeed and the video left is whole."""
    import imageio.v2 as iio

    import shoal.view.animate as animate

    path, real, inner = tmp_path / "a.mp4", animate._write_mp4, []

    def write_mp4(tmp, frames, *args):
        def first_then_inner():
            for i, f in enumerate(frames):
                yield f
                if i == 0 and not inner:  # the first writer's ffmpeg is writing its file
                    inner.append(None)
                    inner[0] = animate_run(evasion_run, path, fps=10, t_from=15.0, t_to=16.0)

        return real(tmp, first_then_inner(), *args)

    monkeypatch.setattr(animate, "_write_mp4", write_mp4)
    outer = animate_run(evasion_run, path, fps=10, t_from=15.0, t_to=17.0)
    assert inner[0] is not None and inner[0].frames == 11 and outer.frames == 21
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    assert len([f for f in iio.get_reader(path)]) == 21  # the last to finish: the first one


def test_a_run_folder_without_its_metrics_still_loads_and_plots(evasion_run, tmp_path):
    """The figures read the recorded tables; a folder whose metrics.json went missing gives
    the same arrays, an empty metrics document, and ``shoal plot`` draws it."""
    import shutil

    folder = tmp_path / "no-metrics"
    shutil.copytree(evasion_run, folder)
    (folder / "metrics.json").unlink()
    whole, bare = load_run(evasion_run), load_run(folder)
    assert bare["meta"] == {} and whole["meta"]
    assert np.array_equal(bare["positions"], whole["positions"])
    result = runner.invoke(app, ["plot", str(folder), "--out", str(tmp_path / "fig")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "fig" / "positions.png").stat().st_size > 0
