"""The ``shoal`` command line.

``shoal run [SCENARIO|FILE] [--seed N] [--set key=value ...] [--duration S] [--out DIR]``
runs a scenario and prints its metrics; ``shoal scenarios`` lists the built-in ones;
``shoal validate FILE`` checks a scenario file. A bad scenario or flag prints one clear message
naming the field and exits with code 2 (no traceback).
"""

from __future__ import annotations

import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from shoal.params import ParamsError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="shoal: fast collective evasion in self-localized UAV swarms.",
    pretty_exceptions_enable=False,
)
console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

EXIT_USAGE = 2

_SUMMARY_ROWS = [
    ("t_s", "s", "interferer first within d_E1 of a member"),
    ("t_d", "s", "first reacting detection"),
    ("t_e", "s", "all members Active or Passive"),
    ("t_ed", "s", "t_e - t_d"),
    ("t_ds", "s", "t_d - t_s"),
    ("min_agent_distance", "m", "closest two agents ever"),
    ("collisions", "", "contact onsets (< 2 body radii)"),
    ("min_interferer_distance", "m", "closest agent-interferer approach"),
    ("mean_interferer_distance", "m", "mean over agents and time"),
    ("max_groups", "", "most connected groups (fragmentation)"),
    ("alarm_steps", "steps", "alarm propagation"),
    ("clear_steps", "steps", "all-clear propagation"),
    ("mean_order", "", "velocity correlation (polarisation)"),
]


def _fail(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(EXIT_USAGE)


def _set_threads(threads: int | None) -> None:
    if threads is None:
        return
    from shoal.jit import set_threads

    try:
        set_threads(threads)
    except ValueError as err:
        _fail(f"--{err}")


def _fmt(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


@app.command("run")
def run_cmd(
    scenario: Annotated[
        str | None, typer.Argument(help="built-in scenario name or YAML file (default: evasion)")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="override the scenario's seed")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="override a field, e.g. --set escape.k=12 --set swarm.n=100"),
    ] = None,
    duration: Annotated[float | None, typer.Option(help="simulated time [s]")] = None,
    out: Annotated[
        Path | None, typer.Option(help="run folder (default: runs/<scenario>-<timestamp>)")
    ] = None,
    force: Annotated[
        bool,
        typer.Option("--force", help="empty the run folder first, whatever it holds"),
    ] = False,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume", help="go on with the interrupted or killed run in --out (its checkpoint)"
        ),
    ] = False,
    threads: Annotated[
        int | None,
        typer.Option(
            help="threads for the compiled kernels (default: all cores; 1 when several runs "
            "share the machine)"
        ),
    ] = None,
) -> None:
    """Run a scenario and write its run folder.

    A folder that already holds the complete run of the same scenario is not run again
    (its metrics are printed); one holding an interrupted, failed or killed run of it is
    refused unless --resume (go on from its checkpoint) or --force (start over); one holding
    other results is refused unless --force (which empties it first).
    """
    from shoal.scenario import load_scenario
    from shoal.simulate import run

    _set_threads(threads)
    overrides = list(set_ or [])
    if seed is not None:
        if seed < 0:
            _fail(f"--seed = {seed}: must be >= 0")
        overrides.append(f"seed={seed}")
    if duration is not None:
        if duration <= 0:
            _fail(f"--duration = {duration}: must be > 0 seconds")
        overrides.append(f"duration={duration}")
    try:
        sc = load_scenario(scenario, overrides)
    except ParamsError as err:
        _fail(str(err))
        return
    folder = out or Path("runs") / f"{sc.name}-{datetime.now():%Y%m%d-%H%M%S}"
    if folder.exists() and not folder.is_dir():
        _fail(f"--out {folder}: exists and is not a folder")
    from shoal.runs import clear_folder, completed_run, folder_state, run_status

    if force and resume:
        _fail("--force and --resume exclude each other: start over, or go on")
    state = folder_state(folder, sc)
    if state == "running":
        _fail(f"--out {folder}: another shoal process is writing this run now")
    if resume and state != "partial":
        _fail(f"--out {folder}: nothing to resume there (it is {state})")
    if state == "same" and not force:
        console.print(f"{folder} already holds this complete run (use --force to run again)")
        _print_summary(completed_run(folder, sc) or {})
        return
    if state == "partial" and not (force or resume):
        doc = run_status(folder)
        _fail(
            f"--out {folder}: holds a {doc['status']} run of this scenario "
            f"({doc.get('steps_run', '?')} of {doc.get('steps_total', '?')} steps); add "
            "--resume to go on from its checkpoint, or --force to start over"
        )
    if state == "other" and not force:
        _fail(
            f"--out {folder}: holds the results of another scenario or seed; choose another "
            "folder or add --force to empty it first"
        )
    if force:
        clear_folder(folder)
    console.print(
        f"shoal: {'resuming' if resume else 'running'} [bold]{sc.name}[/] ({sc.swarm.count} "
        f"agents, {len(sc.interferers)} interferer(s), {sc.duration:g} s, seed {sc.seed})"
    )
    try:
        result = _run_with_progress(run, sc, folder, resume)
    except KeyboardInterrupt:
        err_console.print(
            f"interrupted: what was recorded is in {folder}; --resume goes on from there",
            highlight=False, markup=False,
        )
        raise typer.Exit(130) from None
    except ParamsError as err:  # bad input found late (e.g. an impossible generator request)
        _fail(str(err))
        return
    except Exception as err:  # the simulation itself failed: the folder says so
        err_console.print(
            f"error: the run failed ({type(err).__name__}: {err}); see {folder}/metrics.json",
            highlight=False, markup=False,
        )
        raise typer.Exit(1) from None
    _print_summary(result.metrics)
    console.print(f"run folder: [bold]{folder}[/]  (wall time {result.wall_time:.1f} s)")


def _run_with_progress(run, sc, folder, resume=False):
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    steps = round(sc.duration / sc.timing.control_dt)
    # A bar only for runs long enough to need one.
    if steps * sc.swarm.count < 20_000 or not console.is_terminal:
        return run(sc, folder, resume=resume)
    with Progress(
        TextColumn("simulating"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task("run", total=steps)
        return run(
            sc, folder, progress=lambda k, n: bar.update(task, completed=k), resume=resume
        )


def _print_summary(metrics: dict) -> None:
    table = Table(title="metrics", show_lines=False)
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("unit")
    table.add_column("meaning")
    for key, unit, meaning in _SUMMARY_ROWS:
        if key in metrics:
            table.add_row(key, _fmt(metrics[key]), unit, meaning)
    console.print(table)


@app.command("scenarios")
def scenarios_cmd() -> None:
    """List the built-in scenarios."""
    from shoal.scenario import builtin_scenarios, load_scenario

    table = Table(title="built-in scenarios")
    table.add_column("name")
    table.add_column("agents", justify="right")
    table.add_column("description")
    for name in builtin_scenarios():
        sc = load_scenario(name)
        table.add_row(name, str(sc.swarm.count), " ".join(sc.description.split()))
    console.print(table)


@app.command("validate")
def validate_cmd(
    file: Annotated[str, typer.Argument(help="scenario YAML file (or built-in name)")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="overrides to check")] = None,
) -> None:
    """Check a scenario file; print the resolved scenario on success."""
    from shoal.scenario import load_scenario

    try:
        sc = load_scenario(file, list(set_ or []))
    except ParamsError as err:
        _fail(str(err))
        return
    console.print(f"[green]ok[/]: {file} is a valid scenario ({sc.name}, {sc.swarm.count} agents)")


@app.command("plot")
def plot_cmd(
    run_dir: Annotated[Path, typer.Argument(help="a run folder written by shoal run")],
    out: Annotated[
        Path | None, typer.Option(help="where to write (default: the run folder)")
    ] = None,
) -> None:
    """Draw the paper-style figures of a run folder (PNG)."""
    from shoal.plots import plot_run

    if not run_dir.is_dir():
        _fail(f"{run_dir}: not a folder")
    try:
        paths = plot_run(run_dir, out)
    except FileNotFoundError as err:
        _fail(str(err))
        return
    for p in paths:
        console.print(f"wrote {p}")


@app.command("reproduce")
def reproduce_cmd(
    out: Annotated[Path, typer.Option(help="report folder")] = Path("runs/reproduce"),
    seeds: Annotated[int, typer.Option(help="seeds per experiment (mean and spread)")] = 3,
    only: Annotated[
        list[str] | None, typer.Option("--only", help="run only these experiments (by key)")
    ] = None,
    duration_scale: Annotated[
        float, typer.Option(help="shorten every run by this factor (quick looks)")
    ] = 1.0,
) -> None:
    """Run every experiment of the paper's section 5 and write report.md / report.html."""
    if seeds < 1:
        _fail(f"--seeds = {seeds}: must be >= 1")
    if not 0 < duration_scale <= 1:
        _fail(f"--duration-scale = {duration_scale}: must be in (0, 1]")
    try:
        from shoal.reproduce import reproduce
    except ImportError as err:
        _fail(f"shoal reproduce needs the plot extra: pip install 'shoal[plot]' ({err})")
        return
    try:
        reproduce(
            out, seeds=seeds, duration_scale=duration_scale, experiments=only, log=console.print
        )
    except ValueError as err:
        _fail(str(err))
    except KeyboardInterrupt:
        err_console.print(f"interrupted: finished runs are kept in {out}; re-run to resume")
        raise typer.Exit(130) from None


@app.command("metrics", hidden=True)
def metrics_cmd(run_dir: Path) -> None:
    """Print the metrics of a run folder."""
    path = run_dir / "metrics.json"
    if not path.exists():
        _fail(f"{run_dir}: no metrics.json (is it a run folder?)")
    _print_summary(json.loads(path.read_text())["metrics"])


def main() -> None:
    """Console entry point."""
    try:
        app()
    except ParamsError as err:  # pragma: no cover - commands catch their own
        err_console.print(f"error: {err}")
        sys.exit(EXIT_USAGE)


if __name__ == "__main__":
    main()
