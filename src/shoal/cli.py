"""The ``shoal`` command line.

``shoal run [SCENARIO|FILE] [--seed N] [--set key=value ...] [--duration S] [--out DIR]``
runs a scenario and prints its metrics; ``shoal scenarios`` lists the built-in ones;
``shoal validate FILE`` checks a scenario file (and prints it resolved); ``shoal plot``,
``shoal animate`` and ``shoal export`` draw, animate or export a run folder
(docs/visualisation.md), each checking its extra first.

Every failure prints one line on stderr (two with a hint) and exits with a code saying what
went wrong: 2 for bad input (an invalid scenario or parameter, a file that cannot be read, a
bad flag, an output place that cannot be written), 1 for a run that failed, 130 on Ctrl-C. No
traceback is shown unless ``--debug`` is given (``shoal --debug run ...``) or the environment
sets ``SHOAL_DEBUG=1``. One handler (:class:`ShoalGroup`) does this for every command.
"""

from __future__ import annotations

import gc

from shoal.sim import stopping

if __name__ in ("__main__", "__mp_main__") or stopping.is_command():
    stopping.take_signals()  # before the heavy imports below (a sweep's worker: dies with it)
    # The garbage collector every 20,000 new objects, not Python's 700: the start-up (imports,
    # the configuration models, numba's registries) makes hundreds of thousands of objects and
    # almost no garbage, and at 700 the collector ran about 330 times over them, two of those
    # passes over every object (about 0.2 s of a small run's CPU).
    gc.set_threshold(20_000, *gc.get_threshold()[1:])

import errno
import functools
import json
import math
import os
import re
import sys
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import ValidationError
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from rich.text import Text
from typer.core import TyperGroup
from typer.exceptions import TyperException

from shoal.inputs import bound_message, flat, folder_name
from shoal.onboard.params import ParamsError

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

#: OSError codes that mean the run itself failed, not that the user named a bad place.
_RUN_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO, errno.ENOMEM}
#: Of those, a lack of room: a full disk, a quota, a file-size limit (``ulimit -f``)
_ROOM_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}
_ROOM_HINT = (
    "what was written is kept: make room (or raise the limit), then run the same command "
    "again (shoal run: with --resume)"
)
_DEBUG_HINT = "run with --debug (or SHOAL_DEBUG=1) for the traceback"


def _debug_env() -> bool:
    return os.environ.get("SHOAL_DEBUG", "").strip().lower() in {"1", "true", "yes", "on"}


def _classify(err: BaseException) -> tuple[int, str, str | None]:
    """Exit code, one-line message and optional hint for an exception a command raised."""
    if isinstance(err, ParamsError):
        return EXIT_USAGE, str(err), None
    if isinstance(err, ValidationError):
        from shoal.onboard.params import format_validation_error

        return EXIT_USAGE, format_validation_error(err, err.title), None
    if isinstance(err, OSError):
        where = f"{flat(str(err.filename), 160)}: " if err.filename else ""
        reason = err.strerror or str(err)
        if err.errno in _RUN_ERRNOS:
            hint = _ROOM_HINT if err.errno in _ROOM_ERRNOS else None
            return EXIT_FAILED, f"the run failed writing its output: {where}{reason}", hint
        return EXIT_USAGE, f"cannot use {where}{reason}", None
    if isinstance(err, json.JSONDecodeError):
        return EXIT_USAGE, f"a JSON file cannot be read ({err.msg} at line {err.lineno})", None
    if type(err).__module__.startswith("pyarrow"):
        return EXIT_USAGE, f"a Parquet table cannot be read ({flat(str(err), 300)})", None
    if isinstance(err, MemoryError):
        return EXIT_FAILED, "out of memory: use fewer agents or a shorter run", None
    text = flat(str(err), 300)
    return EXIT_FAILED, f"failed: {type(err).__name__}{': ' + text if text else ''}", _DEBUG_HINT


class ShoalGroup(TyperGroup):
    """The command group with the one error handler of the module docstring: :meth:`invoke`
    turns what a command raises into one line and an exit code, :meth:`main` prints typer's
    own usage errors (exit 2) on one line with a hint."""

    def main(
        self,
        args: Any = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, False, **extra)
        except TyperException as err:
            code = getattr(err, "exit_code", 1)
            ctx = getattr(err, "ctx", None)
            if type(err).__name__ == "NoArgsIsHelpError" or not hasattr(err, "format_message"):
                err.show()  # type: ignore[attr-defined]  # the help text
                sys.exit(code)
            hint = f"try '{ctx.command_path} --help'" if ctx is not None else None
            _print_error(err.format_message(), hint)
            sys.exit(code)
        except typer.Abort as err:
            if isinstance(err.__cause__ or err.__context__, KeyboardInterrupt):
                err_console.print("interrupted", markup=False)  # Ctrl-C while parsing
                sys.exit(EXIT_INTERRUPTED)
            err_console.print("aborted", markup=False)
            sys.exit(EXIT_FAILED)
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except (TyperException, typer.Exit, typer.Abort):  # usage errors, exits: typer's own
            raise
        except KeyboardInterrupt:
            if ctx.params.get("debug") or _debug_env():
                raise
            err_console.print("interrupted", markup=False, highlight=False)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except Exception as err:
            if ctx.params.get("debug") or _debug_env():
                raise
            if isinstance(err, BrokenPipeError):  # the reader went away (shoal ... | head)
                raise typer.Exit(EXIT_FAILED) from None
            if stopping.requested is not None:  # a library made its own error of the interrupt
                err_console.print("interrupted", markup=False, highlight=False)
                raise typer.Exit(EXIT_INTERRUPTED) from None
            code, message, hint = _classify(err)
            _print_error(message, hint)
            raise typer.Exit(code) from None


app = typer.Typer(
    cls=ShoalGroup,
    add_completion=False,
    no_args_is_help=True,
    help="shoal: fast collective evasion in self-localized UAV swarms.",
    pretty_exceptions_enable=False,
    # plain help (click's): paragraphs rewrapped to the terminal, flags without a metavar,
    # brackets such as "[s]" kept as text
    rich_markup_mode=None,
)
console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)


def _print_version(value: bool) -> None:
    if value:
        import shoal

        console.print(f"shoal {shoal.__version__}", markup=False, highlight=False)
        raise typer.Exit()


@app.callback()
def _options(
    debug: Annotated[
        bool,
        typer.Option(
            "--debug",
            help="show the traceback of a failure (also: environment SHOAL_DEBUG=1)",
        ),
    ] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            help="print shoal's version and exit",
            callback=_print_version,
            is_eager=True,
        ),
    ] = False,
) -> None:
    """shoal: fast collective evasion in self-localized UAV swarms."""
    _OPTIONS["debug"] = debug


_SUMMARY_ROWS = [
    ("t_s", "s", "interferer first within d_E1 of a member"),
    ("t_d", "s", "first reacting detection"),
    ("t_e", "s", "all members Active or Passive"),
    ("t_ed", "s", "t_e - t_d"),
    ("t_ds", "s", "t_d - t_s"),
    ("min_agent_distance", "m", "closest two agents ever"),
    ("collisions", "", "contact onsets (< 2 body radii)"),
    ("captures", "", "interferer within the capture radius of an agent (onsets)"),
    ("t_capture", "s", "first capture"),
    ("agents_lost", "", "agents lost to faults"),
    ("stuck_alarm_s", "s", "longest Passive after the last genuine Active"),
    ("min_interferer_distance", "m", "closest agent-interferer approach"),
    ("mean_interferer_distance", "m", "mean over agents and time"),
    ("max_groups", "", "most connected groups (fragmentation)"),
    ("alarm_steps", "steps", "alarm propagation"),
    ("clear_steps", "steps", "all-clear propagation"),
    ("mean_order", "", "velocity correlation (polarisation)"),
]


def _print_error(message: str, hint: str | None = None) -> None:
    """``error: message`` on one line (no markup read from it, length bounded), then the
    hint, if any, on a second."""
    text = " ".join(bound_message(message).split("\n"))
    err_console.print(Text("error: ", style="bold red") + Text(text), highlight=False)
    if hint:
        err_console.print(Text(f"hint: {hint}"), highlight=False)


#: ``--debug`` of this invocation (set by the group's callback).
_OPTIONS = {"debug": False}


def _debug_on() -> bool:
    """``shoal --debug`` or ``SHOAL_DEBUG=1``."""
    return _debug_env() or _OPTIONS["debug"]


def _fail(message: str) -> None:
    """Exit 2 with ``message`` on one line; with --debug, the traceback of the exception
    being handled first (a command that turns an error into a message still shows it)."""
    if _debug_on() and sys.exc_info()[1] is not None:
        import traceback

        traceback.print_exc()
    _print_error(message)
    raise typer.Exit(EXIT_USAGE)


def _extra_line(command: str, extra: str, missing: list[str] | None = None) -> str:
    """The one line of a missing extra: what needs it, what is missing, the install."""
    what = f" ({', '.join(missing)} not installed)" if missing else ""
    return f"{command} needs the {extra} extra{what}: pip install 'shoal[{extra}]'"


def _set_threads(threads: str | None) -> None:
    if threads is None:
        return
    from shoal.jit import set_threads

    value: int | str = threads.strip().lower()
    if value != "auto":
        try:
            value = int(value)
        except ValueError:
            value = threads
    try:
        set_threads(value)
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
    ctx: typer.Context,
    scenario: Annotated[
        str | None, typer.Argument(help="built-in scenario name or YAML file (default: evasion)")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="override the scenario's seed")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="override a field, e.g. --set escape.k=12 --set swarm.n=100",
        ),
    ] = None,
    duration: Annotated[float | None, typer.Option(help="simulated time [s]")] = None,
    out: Annotated[
        Path | None, typer.Option(help="run folder (default: runs/<scenario>-<timestamp>)")
    ] = None,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="empty the run folder first, whatever run it holds (a sweep's, study's or "
            "reproduction's folder is refused)",
        ),
    ] = False,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume", help="go on with the interrupted or killed run in --out (its checkpoint)"
        ),
    ] = False,
    threads: Annotated[
        str,
        typer.Option(
            help="threads for the compiled kernels: auto (every core, idle threads sleeping; "
            "a run of 500 agents or more times one thread against every core as it goes and "
            "keeps the faster) or a number (1 when several runs share the machine)"
        ),
    ] = "auto",
    controller: Annotated[
        str | None,
        typer.Option(
            help="a user's onboard controller factory, MODULE:NAME or FILE.py:NAME (e.g. a "
            "learned policy: shoal.studies.envs.policy_controller), run per agent"
        ),
    ] = None,
) -> None:
    """Run a scenario and write its run folder.

    A folder that already holds the complete run of the same scenario is not run again
    (its metrics are printed); one holding an interrupted, failed or killed run of it is
    refused unless --resume (go on from its checkpoint) or --force (start over); one holding
    other results is refused unless --force (which empties it first).
    """
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import CHECKPOINT, run

    _set_threads(threads)
    factory = _load_controller(controller) if controller is not None else None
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
    folder = out or Path("runs") / f"{folder_name(sc.name)}-{datetime.now():%Y%m%d-%H%M%S}"
    if folder.exists() and not folder.is_dir():
        _fail(f"--out {folder}: exists and is not a folder")
    from shoal.sim.runs import (
        FOLDER_KINDS,
        clear_folder,
        completed_run,
        controller_problem,
        folder_kind,
        folder_problem,
        folder_state,
        foreign_files,
        hold_folder,
        run_status,
    )

    if force and resume:
        _fail("--force and --resume exclude each other: start over, or go on")
    kind = folder_kind(folder)
    if kind not in (None, "run"):  # another command's results: --force does not empty them
        _fail(f"--out {folder}: holds {FOLDER_KINDS[kind]}, not a run; choose another folder")
    foreign = foreign_files(folder)
    if foreign is not None:  # --force does not empty it either
        _fail(f"--out {folder}: holds {foreign}, not a run; choose another folder")
    # one writer: the folder's lock, held until the command ends (a second process is refused)
    ctx.with_resource(hold_folder(folder))
    state = folder_state(folder, sc, factory)
    if state == "running":
        _fail(f"--out {folder}: another shoal process is writing this run now")
    if state == "damaged" and not force:
        _fail(
            f"--out {folder}: says it holds this complete run, but "
            f"{folder_problem(folder)}; add --force to run it again"
        )
    other = "the results of another scenario, seed or version of shoal"
    if state == "other":  # the same scenario, but a run of another controller factory
        other = controller_problem(folder, factory) or other
    if resume and state in ("empty", "other"):
        what = "it holds no run" if state == "empty" else f"it holds {other}"
        _fail(f"--out {folder}: nothing to resume there ({what})")
    if state == "same" and not force:  # also with --resume: the run is complete
        console.print(
            f"{folder} already holds this complete run (use --force to run again)", markup=False
        )
        done = completed_run(folder, sc, factory) or {}
        _print_summary(done)
        _print_unsafe(done, sc, folder)
        return
    if state == "partial" and not (force or resume):
        doc = run_status(folder)
        what = {
            "interrupted": "an interrupted run of this scenario",
            "failed": "a failed run of this scenario",
            "killed": "a killed run of this scenario",
        }.get(doc["status"], "a run of this scenario whose metrics.json cannot be read")
        done = (
            f" ({doc['steps_run']} of {doc.get('steps_total', '?')} steps)"
            if "steps_run" in doc
            else ""
        )
        if (folder / CHECKPOINT).is_file():
            how = "add --resume to go on from its checkpoint, or --force to start over"
        else:  # stopped before its first checkpoint, or a replica of an ensemble
            how = "it holds no checkpoint of its own: add --resume or --force to start over"
        _fail(f"--out {folder}: holds {what}{done}; {how}")
    if state == "other" and not force:
        _fail(f"--out {folder}: holds {other}; choose another folder or add --force to empty "
              "it first")  # fmt: skip
    if force:
        clear_folder(folder)
    from shoal.sim.stopping import take_late_stop

    def header(resumed_at: int | None) -> None:  # once the folder is ready: after any refusal
        console.print(
            f"shoal: {'resuming' if resume else 'running'} [bold]{escape(sc.name)}[/] "
            f"({sc.swarm.count} agents, {len(sc.interferers)} interferer(s), {sc.duration:g} s, "
            f"seed {sc.seed})"
        )

    try:
        run = functools.partial(run, controller=factory, started=header)
        result = _run_with_progress(run, sc, folder, resume)
    except KeyboardInterrupt:
        err_console.print(
            f"interrupted: what was recorded is in {folder}; --resume goes on from there",
            highlight=False,
            markup=False,
        )
        raise typer.Exit(130) from None
    # any other error: the one handler (ShoalGroup) says it in one line; the run folder's
    # metrics.json says "failed" with the error
    _print_summary(result.metrics)
    console.print(
        f"run folder: [bold]{escape(str(folder))}[/]  (wall time {result.wall_time:.1f} s)"
    )
    _print_unsafe(result.metrics, sc, folder, result.timeseries)
    late = take_late_stop()  # a signal while the run wrote its end: the run is complete
    if late is not None:
        err_console.print(
            f"interrupted ({late}) as the run ended: the complete run is in {folder}",
            highlight=False,
            markup=False,
        )
        raise typer.Exit(EXIT_INTERRUPTED)


def _load_controller(spec: str):
    """The controller factory ``MODULE:NAME`` or ``FILE.py:NAME`` names (one line if not)."""
    import importlib
    import importlib.util

    where, _, name = spec.rpartition(":")
    if not where or not name.isidentifier():
        _fail(f"--controller {flat(spec, 120)}: expected MODULE:NAME or FILE.py:NAME")
    path = Path(where)
    if where.endswith(".py") and not path.is_file():
        _fail(f"--controller {flat(spec, 120)}: no such file {flat(where, 120)}")
    try:
        if where.endswith(".py"):
            mod_spec = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(mod_spec)  # type: ignore[arg-type]
            mod_spec.loader.exec_module(module)  # type: ignore[union-attr]
        else:
            module = importlib.import_module(where)
    except (Exception, SystemExit) as err:  # the user's module failed as it was imported
        why = flat(f"{type(err).__name__}: {err}", 200)
        _fail(f"--controller {flat(spec, 120)}: cannot import it ({why})")
    factory = getattr(module, name, None)
    if not callable(factory):
        _fail(f"--controller {flat(spec, 120)}: {name} is not a controller factory in it")
    return factory


def _run_with_progress(run, sc, folder, resume=False):
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    steps = round(sc.duration / sc.timing.control_dt)
    # Progress only for runs long enough to need it: a bar on a terminal, else a plain line
    # every PROGRESS_SECONDS (a log file, a cluster job).
    if steps * sc.swarm.count < 20_000:
        return run(sc, folder, resume=resume)
    if not console.is_terminal:
        return run(sc, folder, progress=_progress_lines(steps), resume=resume)
    with Progress(
        TextColumn("simulating"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task("run", total=steps)
        return run(sc, folder, progress=lambda k, n: bar.update(task, completed=k), resume=resume)


#: Wall time between two progress lines when stdout is not a terminal [s].
PROGRESS_SECONDS = 10.0


def _progress_lines(total: int, every: float = PROGRESS_SECONDS, clock=None):
    """A progress callback ``(step, total)`` printing ``simulating: 1200/6000 steps (20 %),
    about 40 s left`` at most every ``every`` seconds of wall time, and at the last step."""
    import time as _t

    clock = clock or _t.monotonic
    state = {"start": clock(), "last": clock(), "first": None}

    def update(k: int, n: int = total) -> None:
        now = clock()
        if state["first"] is None:
            state["first"] = k
        if now - state["last"] < every and k < n:
            return
        state["last"] = now
        ran = k - state["first"]
        left = (n - k) * (now - state["start"]) / ran if ran > 0 and k < n else None
        eta = f", about {left:.0f} s left" if left is not None else ""
        print(f"simulating: {k}/{n} steps ({100 * k / max(n, 1):.0f} %){eta}", flush=True)

    return update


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


def _print_unsafe(metrics: dict, sc, folder: Path, timeseries=None) -> None:
    """The lines of a run's output that say it went wrong (shoal.sim.metrics.safety): a stuck
    alarm and a split, then, last, the line of an unsafe run."""
    from shoal.sim.metrics.safety import health_warnings, run_warning, stuck_after

    stuck = stuck_after(sc.params.protocol.origin_expiry)
    lines = health_warnings(
        metrics, stuck, sc.params.neighbor_radius, folder, sc.params.escape.d_e1,
        sc.params.protocol.rules,
    )
    for line in lines:
        console.print(Text(line, style="bold yellow"), highlight=False, soft_wrap=True)
    line = run_warning(metrics, sc.params.safety_distance, folder, timeseries)
    if line is not None:
        console.print(Text(line, style="bold red"), highlight=False, soft_wrap=True)


@app.command("scenarios")
def scenarios_cmd(
    show: Annotated[
        str | None,
        typer.Option(
            "--show",
            help="print this built-in scenario's file (a starting point: shoal scenarios "
            "--show evasion > my-scenario.yaml)",
        ),
    ] = None,
    long: Annotated[
        bool, typer.Option("--long", help="every scenario's full description, in a table")
    ] = False,
) -> None:
    """List the built-in scenarios (one line each: name, agents, what it is), or print one
    as a starting file."""
    from shoal.sim.scenario import builtin_scenarios, load_scenario

    if show is not None:
        files = builtin_scenarios()
        if show not in files:
            _fail(f"--show {flat(show, 80)}: no such built-in scenario; the built-in ones: "
                  f"{', '.join(files)}")  # fmt: skip
        sys.stdout.write(files[show].read_text())
        return

    rows = []
    for name in builtin_scenarios():
        sc = load_scenario(name)
        rows.append((name, sc.swarm.count, " ".join(sc.description.split())))
    if long:
        table = Table(title="built-in scenarios")
        table.add_column("name")
        table.add_column("agents", justify="right")
        table.add_column("description")
        for name, count, text in rows:
            table.add_row(name, str(count), text)
        console.print(table)
        return
    width = max(len(r[0]) for r in rows)
    for name, count, text in rows:
        sys.stdout.write(
            f"{name:<{width}}  {count:>5} agents  {_first_sentence(text, 82 - width)}\n"
        )
    sys.stdout.write("(shoal scenarios --long: the full descriptions; --show NAME: the file)\n")


def _first_sentence(text: str, most: int) -> str:
    """The first sentence of ``text``, cut to ``most`` characters at a word (with "...")."""
    end = text.find(". ")
    first = text if end < 0 else text[: end + 1]
    if len(first) <= most:
        return first
    return first[: most - 3].rsplit(" ", 1)[0].rstrip(",;:") + "..."


@app.command("validate")
def validate_cmd(
    file: Annotated[str, typer.Argument(help="scenario YAML file (or built-in name)")],
    set_: Annotated[
        list[str] | None, typer.Option("--set", metavar="KEY=VALUE", help="overrides to check")
    ] = None,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="only say ok (not the resolved scenario)")
    ] = False,
) -> None:
    """Check a scenario file: every field, the run's size and its memory estimate; print the
    resolved scenario (every field, defaults filled in, as YAML) unless --quiet."""
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import check_world

    try:
        sc = load_scenario(file, list(set_ or []))
        check_world(sc)  # a forest whose poles do not fit
    except ParamsError as err:
        _fail(str(err))
        return
    from shoal.sim.scenario import RUNTIME_BYTES

    total = sc.memory_estimate()
    summary = (
        f"{flat(file, 200)} is a valid scenario ({sc.name}, {sc.swarm.count} agents, "
        f"{round(sc.duration / sc.timing.control_dt):,} steps; memory: about "
        f"{_megabytes(total - RUNTIME_BYTES)} for the run, {_megabytes(total)} with "
        "Python and the compiled kernels)"
    )
    if quiet:
        console.print(Text("ok", style="green") + Text(f": {summary}"), highlight=False)
        return
    # YAML on stdout, the verdict a comment above it
    sys.stdout.write(f"# ok: {summary}\n# the resolved scenario, every field:\n{sc.to_yaml()}")


def _megabytes(size: float) -> str:
    """``size`` bytes as ``12 MB`` (``0.4 MB`` below 1 MB)."""
    mb = max(size, 0.0) / 1e6
    return f"{mb:,.0f} MB" if mb >= 1 else f"{mb:.1f} MB"


#: The modules each extra brings, by the import name a command needs.
EXTRAS = {
    "plot": ("matplotlib", "markdown"),
    "viz": ("PIL", "imageio_ffmpeg", "foxglove", "mcap"),
    "ros": ("rosbags",),
}
_DISTRIBUTIONS = {"PIL": "pillow", "imageio_ffmpeg": "imageio-ffmpeg", "foxglove": "foxglove-sdk"}


def _need(command: str, extra: str, modules: tuple[str, ...] | None = None) -> None:
    """Stop with one line naming the extra to install when a module ``command`` needs is
    missing: before the command does any work."""
    import importlib.util

    missing = []
    for mod in modules if modules is not None else EXTRAS[extra]:
        try:
            found = importlib.util.find_spec(mod) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            missing.append(_DISTRIBUTIONS.get(mod, mod))
    if missing:
        _print_error(_extra_line(f"shoal {command}", extra, missing))
        raise typer.Exit(EXIT_USAGE)


@app.command("plot")
def plot_cmd(
    run_dir: Annotated[Path, typer.Argument(help="a run folder written by shoal run")],
    out: Annotated[
        Path | None, typer.Option(help="where to write (default: the run folder)")
    ] = None,
    format_: Annotated[
        str, typer.Option("--format", help="png, pdf or svg (vector, for a paper)")
    ] = "png",
    dpi: Annotated[int, typer.Option(help="dots per inch of a PNG")] = 120,
    width: Annotated[
        float | None,
        typer.Option(help="figure width [in] (default: each figure's own; paper: 3.5 or 7.16)"),
    ] = None,
    style: Annotated[
        str,
        typer.Option(
            help="screen, or paper: a two-column paper's 3.5 in column (7.16 in for the "
            "shock figures), 8 pt serif fonts, thin lines, no titles, tight margins"
        ),
    ] = "screen",
) -> None:
    """Draw the paper-style figures of a run folder (PNG, PDF or SVG)."""
    _need("plot", "plot", ("matplotlib",))
    from shoal.view.plots import FORMATS, FigureStyle, plot_run

    if format_ not in FORMATS:
        _fail(f"--format {flat(format_, 40)}: one of {', '.join(FORMATS)}")
    if style not in ("screen", "paper"):
        _fail(f"--style {flat(style, 40)}: screen or paper")
    try:
        look = FigureStyle(fmt=format_, dpi=dpi, width=width, paper=style == "paper")
    except ValueError as err:
        _fail(f"--{err}")
        return
    if not run_dir.is_dir():
        _fail(f"{flat(str(run_dir), 160)}: not a folder")
    _check_run_folder(run_dir)
    _say_stopped(run_dir, "the figures show")
    try:
        paths = plot_run(run_dir, out, log=_say, style=look)
    except FileNotFoundError as err:
        _fail(str(err))
        return
    except (ValueError, KeyError, IndexError, TypeError) as err:  # a truncated or odd folder
        _fail(
            f"{flat(str(run_dir), 160)}: cannot plot this run folder "
            f"({type(err).__name__}: {flat(str(err), 300)})"
        )
        return
    for p in paths:
        console.print(f"wrote {p}", markup=False, highlight=False)


def _check_run_folder(run_dir: Path) -> None:
    """Refuse (one line) a run folder whose tables do not hold what its progress.json says
    (a missing, damaged or foreign part, a part of another schema)."""
    from shoal.inputs import load_json_file, read_text_file
    from shoal.sim.recording import PROGRESS, verify_tables

    if not run_dir.is_dir():
        return
    for name, read in (("metrics.json", load_json_file), ("scenario.yaml", read_text_file),
                       ("obstacles.json", load_json_file)):  # fmt: skip
        path = run_dir / name
        if path.exists() or path.is_symlink():
            read(path, f"run's {name}")  # a regular, bounded file of its kind, or exit 2
    if (run_dir / PROGRESS).exists() or (run_dir / PROGRESS).is_symlink():
        problem = verify_tables(run_dir)
        if problem is not None:
            _fail(f"{flat(str(run_dir), 160)}: cannot be read: {problem}")


def _say(line: str) -> None:
    console.print(line, markup=False, highlight=False)


def _say_stopped(run_dir: Path, what: str) -> None:
    """A line saying that ``run_dir`` holds a run that did not complete (what ``what`` shows
    is what it recorded)."""
    from shoal.sim.runs import stop_note

    note = stop_note(run_dir)
    if note is not None:
        _say(f"{flat(str(run_dir), 160)}: not a complete run ({note}); {what} what it recorded")


@app.command("animate")
def animate_cmd(
    run_dir: Annotated[Path, typer.Argument(help="a run folder written by shoal run")],
    out: Annotated[
        Path | None,
        typer.Option(help="the video: FILE.mp4 or FILE.gif (default: RUN_DIR/animation.mp4)"),
    ] = None,
    fps: Annotated[
        float | None, typer.Option(help="frames per second (default: 20 for MP4, 10 for GIF)")
    ] = None,
    speed: Annotated[float, typer.Option(help="simulated seconds per second of video")] = 1.0,
    from_: Annotated[
        float | None, typer.Option("--from", help="first simulated time shown [s]")
    ] = None,
    to: Annotated[float | None, typer.Option("--to", help="last simulated time shown [s]")] = None,
    width: Annotated[
        int | None, typer.Option(help="frame width [px] (default: 800 MP4, 560 GIF)")
    ] = None,
    style: Annotated[
        str,
        typer.Option(
            help="the swarm as points (a disc per agent), density (agents per cell, Active "
            "agents on top) or auto (density from 2000 agents)"
        ),
    ] = "auto",
    trail: Annotated[float, typer.Option(help="length of the agents' trails [s]")] = 2.0,
) -> None:
    """Write an MP4 or GIF of a run: top view (and a side view for a 3-D group), agents
    coloured by mode, interferers, trails, the time and the mode counts. Headless."""
    target = out if out is not None else run_dir / "animation.mp4"
    fmt = target.suffix.lower()
    if fmt not in (".mp4", ".gif"):
        _fail(f"--out {flat(str(target), 160)}: the file must end in .mp4 or .gif")
    _need("animate", "viz", ("PIL", "imageio_ffmpeg") if fmt == ".mp4" else ("PIL",))
    if not run_dir.is_dir():
        _fail(f"{flat(str(run_dir), 160)}: not a folder")
    if width is not None and not 160 <= width <= 4096:
        _fail(f"--width = {width}: must be from 160 to 4096 px")
    if not math.isfinite(trail) or trail < 0:
        _fail(f"--trail = {trail:g}: must be a finite number >= 0 s")
    if fps is not None and (not math.isfinite(fps) or not 0.1 <= fps <= 240):
        _fail(f"--fps = {fps:g}: must be from 0.1 to 240 frames per second")
    for name, value in (("--from", from_), ("--to", to)):
        if value is not None and not math.isfinite(value):
            _fail(f"{name} = {value:g}: must be a finite time [s]")
    if not math.isfinite(speed) or not 0 < speed <= 1e6:
        _fail(f"--speed = {speed:g}: must be a number > 0 and at most 1e6 (simulated seconds "
              "per second of video)")  # fmt: skip
    _check_run_folder(run_dir)
    _say_stopped(run_dir, "the video shows")
    from shoal.view.animate import animate_run

    try:
        info = animate_run(
            run_dir, target, fps=fps, speed=speed, t_from=from_, t_to=to, width=width,
            style=style, trail=trail, log=_say,
        )  # fmt: skip
    except FileNotFoundError as err:
        _fail(str(err))
        return
    except ValueError as err:
        _fail(str(err))
        return
    _say(
        f"wrote {info.path} ({info.frames} frames, {info.width}x{info.height} px, "
        f"{info.t_from:.1f}-{info.t_to:.1f} s of the run at {info.fps:g} fps)"
    )


@app.command("export")
def export_cmd(
    run_dir: Annotated[Path, typer.Argument(help="a run folder written by shoal run")],
    to: Annotated[
        str,
        typer.Option(
            "--to",
            help="the format: mcap (Foxglove, Lichtblick), rosbag1 (a .bag) or rosbag2 (a "
            "folder) for RViz, rosbag play and ros2 bag play",
        ),
    ] = "mcap",
    out: Annotated[
        Path | None,
        typer.Option(help="the file (default: RUN_DIR/run.mcap, run.bag or run_rosbag2)"),
    ] = None,
    events: Annotated[
        str | None,
        typer.Option(help="event kinds to export, comma-separated (default: every one)"),
    ] = None,
) -> None:
    """Export a run for a log viewer: an MCAP file with a scene entity per agent (coloured
    by mode) and interferer (foxglove.SceneUpdate), the events as foxglove.Log messages and
    the metric series as a plottable JSON topic (docs/visualisation.md); or a ROS 1 / ROS 2
    bag of standard messages: odometry per agent and interferer, the modes, the events as
    log messages (docs/ros.md)."""
    if to not in ("mcap", "rosbag1", "rosbag2"):
        _fail(f"--to = {flat(to, 40)}: the formats are: mcap, rosbag1, rosbag2")
    if to == "mcap":
        _need("export", "viz", ("foxglove",))
    else:
        _need("export", "ros")
    if not run_dir.is_dir():
        _fail(f"{flat(str(run_dir), 160)}: not a folder")
    _check_run_folder(run_dir)
    _say_stopped(run_dir, "the export holds")
    if out is not None and not out.parent.is_dir():
        _fail(f"--out {flat(str(out), 160)}: the folder {flat(str(out.parent), 160)} does not "
              "exist")  # fmt: skip
    kinds = None
    if events is not None:
        from shoal.sim.scenario import EVENT_KINDS

        kinds = [k.strip() for k in events.split(",") if k.strip()]
        bad = [k for k in kinds if k not in EVENT_KINDS]
        if bad:
            _fail(
                f"--events: {flat(', '.join(bad), 80)} not an event kind; the kinds: "
                f"{', '.join(EVENT_KINDS)}"
            )
    from shoal.view.export import export_mcap, export_rosbag

    try:
        if to == "mcap":
            info = export_mcap(run_dir, out, events=kinds, log=_say)
        else:
            info = export_rosbag(run_dir, to, out, events=kinds, log=_say)
    except (FileNotFoundError, ValueError) as err:
        _fail(str(err))
        return
    counts = ", ".join(f"{n:,} on {topic}" for topic, n in info.messages.items())
    _say(f"wrote {info.path} ({counts})")


ros_app = typer.Typer(
    cls=ShoalGroup, no_args_is_help=True, add_completion=False,
    help="shoal over ROS 1: the onboard controller as a node, the simulator as a world "
    "(software in the loop), docs/ros.md.",
)  # fmt: skip
app.add_typer(ros_app, name="ros")


def _ros_scenario(scenario, set_, duration):
    from shoal.sim.scenario import load_scenario

    overrides = list(set_ or [])
    if duration is not None:
        if duration <= 0:
            _fail(f"--duration = {duration}: must be > 0 seconds")
        overrides.append(f"duration={duration}")
    try:
        return load_scenario(scenario, overrides)
    except ParamsError as err:
        _fail(str(err))


def _ros_imports() -> None:
    from shoal.ros.wire import RosUnavailable, import_ros

    try:
        import_ros()
    except RosUnavailable as err:
        _fail(str(err))


@ros_app.command(
    "node", context_settings={"allow_extra_args": True, "ignore_unknown_options": True}
)
def ros_node_cmd(
    ctx: typer.Context,
    id_: Annotated[int, typer.Option("--id", min=0, help="the UAV's agent id")],
    params: Annotated[
        Path | None, typer.Option(help="YAML file: params:, controller:, n_agents:, topics:, ...")
    ] = None,
) -> None:
    """Run UAV ID's onboard controller as a ROS node until ROS shuts down. Parameters: the
    file, then the node's private namespace on the parameter server; ROS remapping
    arguments (name:=value, __ns:=...) pass through."""
    from shoal.onboard.contract import check_agent_id
    from shoal.ros.node import load_node_config, run_node

    config = load_node_config(str(params) if params is not None else None)  # one line
    try:
        check_agent_id(id_, config.n_agents)
    except ValueError as err:
        _fail(f"--id {str(err).removeprefix('agent_id: ')}")
    _ros_imports()
    run_node(id_, str(params) if params is not None else None, argv=["shoal", *ctx.args])


_SCENARIO_ARG = typer.Argument(help="built-in scenario name or YAML file (default: evasion)")
_SET_OPT = typer.Option(
    "--set", metavar="KEY=VALUE", help="override a field, e.g. --set escape.k=12"
)
_TIMEOUT_HELP = "wall seconds the world waits for a node's answer to a step (then counted)"
_REFERENCE_TIMEOUT_OPT = typer.Option(min=0.01, help=_TIMEOUT_HELP)
_STARTUP_TIMEOUT_OPT = typer.Option(min=0.1, help="wall seconds to wait for every node to connect")


def _ros_folder(sc, out: Path | None) -> Path:
    folder = out or Path("runs") / f"{folder_name(sc.name)}-ros-{datetime.now():%Y%m%d-%H%M%S}"
    if folder.exists() and any(folder.iterdir()):
        _fail(f"--out {folder}: not empty; choose another folder")
    return folder


def _ros_report(result, counters, folder: Path) -> None:
    _print_summary(result.metrics)
    console.print(
        f"run folder: [bold]{escape(str(folder))}[/]  (wall time {result.wall_time:.1f} s; "
        f"{counters['reference_timeouts']} reference timeout(s), {counters['dropped']} "
        "dropped)"
    )


@ros_app.command("world")
def ros_world_cmd(
    scenario: Annotated[str | None, _SCENARIO_ARG] = None,
    set_: Annotated[list[str] | None, _SET_OPT] = None,
    duration: Annotated[float | None, typer.Option(help="simulated time [s]")] = None,
    out: Annotated[Path | None, typer.Option(help="run folder")] = None,
    reference_timeout: Annotated[float, _REFERENCE_TIMEOUT_OPT] = 5.0,
    startup_timeout: Annotated[float, _STARTUP_TIMEOUT_OPT] = 120.0,
) -> None:
    """Run a scenario as the ROS world against nodes started elsewhere (shoal ros node, one
    per UAV, in /uav<j>, lock-step parameters: docs/ros.md); write its run folder."""
    _ros_run("run_world", scenario, set_, duration, out, reference_timeout, startup_timeout)


def _ros_run(
    what: str,
    scenario: str | None,
    set_: list[str] | None,
    duration: float | None,
    out: Path | None,
    reference_timeout: float,
    startup_timeout: float,
) -> None:
    """``shoal ros world`` / ``launch``: the scenario, the run folder, ``shoal.ros.world``'s
    ``what`` (``run_world`` or ``launch``), the report."""
    sc = _ros_scenario(scenario, set_, duration)
    _ros_imports()
    folder = _ros_folder(sc, out)
    from shoal.ros import world

    result, counters = getattr(world, what)(
        sc, folder, reference_timeout=reference_timeout, startup_timeout=startup_timeout,
        log=_say,
    )  # fmt: skip
    _ros_report(result, counters, folder)


@ros_app.command("launch")
def ros_launch_cmd(
    scenario: Annotated[str | None, _SCENARIO_ARG] = None,
    set_: Annotated[list[str] | None, _SET_OPT] = None,
    duration: Annotated[float | None, typer.Option(help="simulated time [s]")] = None,
    out: Annotated[Path | None, typer.Option(help="run folder")] = None,
    reference_timeout: Annotated[float, _REFERENCE_TIMEOUT_OPT] = 5.0,
    startup_timeout: Annotated[float, _STARTUP_TIMEOUT_OPT] = 120.0,
) -> None:
    """Software in the loop: start roscore (unless one answers at ROS_MASTER_URI), the world
    and one node process per UAV; write the run folder (the files of shoal run, and
    ros.json); stop everything started, also on Ctrl-C or an error."""
    _ros_run("launch", scenario, set_, duration, out, reference_timeout, startup_timeout)


#: The experiments of shoal.studies.reproduce.EXPERIMENTS by key (its import is slow; a test checks
#: that the two agree).
REPRODUCE_KEYS = "shock50, shock50-planar, no-evasion, enlarged-detection, evasion, real-flight"


@app.command("reproduce")
def reproduce_cmd(
    out: Annotated[Path, typer.Option(help="report folder")] = Path("runs/reproduce"),
    seeds: Annotated[
        int, typer.Option(help="seeds per experiment (mean and spread), 1 to 1,000")
    ] = 3,
    only: Annotated[
        list[str] | None,
        typer.Option("--only", help=f"run only these experiments: {REPRODUCE_KEYS}, repeatable"),
    ] = None,
    duration_scale: Annotated[
        float, typer.Option(help="shorten every run by this factor (quick looks)")
    ] = 1.0,
    sensing: Annotated[
        str,
        typer.Option(
            help="sensing of the UVDAR experiments: calibrated (UVDAR's filtered estimates "
            "with its match level, the readings' errors at the UVDAR simulator's spread), "
            "filtered (the filtered estimates, the shipped errors), uvdar (the raw readings of "
            "the shipped scenarios) or ideal"
        ),
    ] = "calibrated",
) -> None:
    """Run every experiment of the paper's section 5 and write report.md / report.html."""
    _need("reproduce", "plot")
    if seeds < 1:
        _fail(f"--seeds = {seeds}: must be >= 1")
    if not 0 < duration_scale <= 1:
        _fail(f"--duration-scale = {duration_scale}: must be in (0, 1]")
    if out.exists() and not out.is_dir():
        _fail(f"--out {flat(str(out), 160)}: exists and is not a folder")
    try:
        from shoal.studies.reproduce import reproduce
    except ImportError as err:
        _fail(_extra_line("shoal reproduce", "plot", [getattr(err, "name", None) or str(err)]))
        return
    try:
        reproduce(
            out, seeds=seeds, duration_scale=duration_scale, experiments=only,
            log=console.print, sensing=sensing,
        )  # fmt: skip
    except ValueError as err:
        _fail(str(err))
    except KeyboardInterrupt:
        err_console.print(
            f"interrupted: finished runs are kept in {out}; re-run to resume", markup=False
        )
        raise typer.Exit(EXIT_INTERRUPTED) from None


@app.command("metrics", hidden=True)
def metrics_cmd(run_dir: Path) -> None:
    """Print the metrics of a run folder."""
    from shoal.inputs import read_text_file

    path = run_dir / "metrics.json"
    if not path.exists():
        _fail(f"{flat(str(run_dir), 160)}: no metrics.json (is it a run folder?)")
    try:
        doc = json.loads(read_text_file(path, "metrics"))
        metrics = doc["metrics"]
    except (ValueError, KeyError, TypeError) as err:
        _fail(f"{flat(str(path), 160)}: not a complete metrics file ({flat(str(err))})")
        return
    if not isinstance(metrics, dict):
        _fail(f"{flat(str(path), 160)}: not a complete metrics file (no metrics mapping)")
    _print_summary(metrics)


def _sweep_progress(label: str):
    """A progress callback ``(done, total, failed)``: a bar with ETA on a terminal, else a
    plain line every 10 s (cluster logs); and a closer to call at the end."""
    import time as _t

    if console.is_terminal:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        bar = Progress(
            TextColumn(label),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} runs"),
            TextColumn("{task.fields[failed]} failed"),
            TimeRemainingColumn(),
            console=console,
            transient=True,
        )
        bar.start()
        task = bar.add_task(label, total=None, failed=0)

        def update(done: int, total: int, failed: int) -> None:
            bar.update(task, completed=done, total=total, failed=failed)

        return update, bar.stop
    state = {"last": 0.0, "start": _t.monotonic(), "first": None}

    def update(done: int, total: int, failed: int) -> None:
        now = _t.monotonic()
        if state["first"] is None:
            state["first"] = done
        if now - state["last"] < 10.0 and done < total:
            return
        state["last"] = now
        ran = done - state["first"]
        rate = ran / max(now - state["start"], 1e-9)
        eta = f", about {(total - done) / rate:.0f} s left" if ran and done < total else ""
        print(f"{label}: {done}/{total} runs, {failed} failed{eta}", flush=True)

    return update, lambda: None


#: The sweep specs shipped with shoal (shoal.studies.sweeps.builtin_sweeps; a test checks the two
# agree).
SWEEP_EXAMPLES = "speed-ratio, swarm-size"
OPTIMIZE_EXAMPLES = "evasion-gains, evasion-pareto"
#: A Dask scheduler address: ``[protocol://]host:port``.
_ADDRESS = r"([a-z][a-z0-9+.-]*://)?[^\s/:]+:\d{1,5}"


@app.command("sweep")
def sweep_cmd(
    spec_file: Annotated[
        Path,
        typer.Argument(
            help="sweep spec YAML (docs/sweeps.md) or a shipped example: " + SWEEP_EXAMPLES
        ),
    ],
    out: Annotated[Path | None, typer.Option(help="sweep folder (default: sweeps/<name>)")] = None,
    executor: Annotated[str, typer.Option(help="local (process pool) or dask")] = "local",
    jobs: Annotated[
        int | None, typer.Option(help="worker processes (default: the CPU count)")
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Dask scheduler address, e.g. tcp://host:8786")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="empty the sweep folder first")] = False,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="print the run count and an estimate, run nothing")
    ] = False,
    report: Annotated[bool, typer.Option(help="write the report at the end")] = True,
) -> None:
    """Run a sweep: every varied point x seeds, resumable; then its report.

    Re-running the same command in the same folder keeps every finished run and runs the
    rest; so does a spec that only adds seeds, points or values (a study that grows). A
    folder holding another spec is refused (with what changed) unless --force.
    """
    from shoal.studies.sweeps import EXECUTORS, load_sweep_spec, sweep

    if executor not in EXECUTORS:
        _fail(f"--executor {executor!r}: one of {', '.join(EXECUTORS)}")
    if executor == "dask":  # before anything is read, run or marked
        _need("sweep --executor dask", "cluster", ("distributed",))
    if jobs is not None:
        from shoal.studies.sweeps.execute import check_jobs

        check_jobs(jobs, scheduler is None)  # a ParamsError: one line, exit 2
    if scheduler is not None and not re.fullmatch(_ADDRESS, scheduler):
        _fail(f"--scheduler {flat(scheduler, 80)!r}: not a scheduler address (tcp://host:8786)")
    spec = load_sweep_spec(spec_file)
    folder = out or Path("sweeps") / folder_name(spec.name)
    if dry_run:
        _sweep_dry_run(spec, folder, jobs)
        return
    update, close = _sweep_progress(spec.name)
    try:
        store = sweep(
            spec, folder, executor=executor, jobs=jobs, scheduler=scheduler, force=force,
            progress=update,
        )  # fmt: skip
    except KeyboardInterrupt:
        close()
        err_console.print(
            f"interrupted: finished runs are kept in {folder}; the same command resumes",
            markup=False,
        )
        raise typer.Exit(EXIT_INTERRUPTED) from None
    close()
    doc = json.loads((store.folder / "status.json").read_text())
    console.print(
        f"sweep {spec.name}: {doc['runs_done']}/{doc['runs_total']} runs, "
        f"{doc['runs_failed']} failed; folder {store.folder}",
        markup=False,
    )
    if report:
        try:
            _sweep_report(store.folder, required=False)
        except KeyboardInterrupt:  # the runs are all written: only the report is unfinished
            err_console.print(
                f"interrupted while writing the report: the runs are kept in {store.folder}; "
                f"shoal sweep-report {store.folder} writes it",
                markup=False, highlight=False,
            )  # fmt: skip
            raise typer.Exit(EXIT_INTERRUPTED) from None


def _sweep_dry_run(spec, folder: Path, jobs: int | None) -> None:
    import time as _t

    from shoal.studies.sweeps.execute import base_scenario, check_points, scenario_of
    from shoal.studies.sweeps.store import SweepStore

    runs = spec.runs()
    base = base_scenario(spec)
    check_points(base, spec.set, runs)  # every point, as a real run checks them
    sc = scenario_of(base, spec.set, runs[0])
    done = 0
    if (folder / "spec.yaml").exists():
        # refuses another spec, as a real run would; a grown one keeps every finished run
        done = SweepStore(folder, spec).reusable()
    probe = min(sc.duration, 10.0)
    first = [r for r in runs if r.point == 0][: 20 if spec.ensemble else 1]
    probes = [scenario_of(base, spec.set, r).model_copy(update={"duration": probe}) for r in first]
    from shoal.sim.ensemble import Ensemble

    warm = [p.model_copy(update={"duration": sc.timing.control_dt}) for p in probes[:2]]
    Ensemble(warm).run()  # load the kernels: a first compile is not the sweep's cost
    start = _t.perf_counter()
    ensemble = Ensemble(probes)
    ensemble.run()
    per_run = (_t.perf_counter() - start) / len(probes) * sc.duration / probe
    how = f"an ensemble of {len(probes)} runs" if len(probes) > 1 else "1 run"
    workers = jobs or os.cpu_count() or 1
    left = len(runs) - done
    total = left * per_run / workers
    starts = ""
    if workers > 1 and left > 1:  # the pool's workers start side by side, each as this one
        from shoal.studies.sweeps.execute import worker_start_seconds

        start_s = worker_start_seconds(warm[0])
        total += start_s
        starts = f", of it about {start_s:.2g} s for the workers to start (one measured)"
    console.print(
        f"sweep {spec.name}: {spec.n_points} point(s) x {spec.seeds} seed(s) = {len(runs)} "
        f"runs ({done} already done); about {per_run:.2g} s per run (measured on {how} of "
        f"{probe:g} s of the first point), so about {total:.3g} s on {workers} worker(s)"
        f"{starts}; folder {folder}",
        markup=False,
    )


def _sweep_report(folder: Path, required: bool = True) -> None:
    """Write the sweep report; without the plot extra: fail (``required``) or say how to
    write it later."""
    import importlib.util

    if importlib.util.find_spec("matplotlib") is None:
        line = _extra_line("the sweep report", "plot", ["matplotlib"])
        if required:
            _fail(line)
        err_console.print(
            f"no report: {line}; then: shoal sweep-report {folder}", markup=False, highlight=False
        )
        return
    from shoal.studies.sweeps.analysis import write_report

    path = write_report(folder)
    console.print(f"report: {path}", markup=False)
    from shoal.studies.sweeps.analysis import partial_line, warning_lines

    partial = partial_line(folder)
    if partial is not None:
        console.print(partial, markup=False, highlight=False, soft_wrap=True)

    for line in warning_lines(folder):  # the unsafe line, if any, last
        style = "bold red" if line.startswith("UNSAFE") else "bold yellow"
        console.print(Text(line, style=style), highlight=False, soft_wrap=True)


@app.command("sweep-report")
def sweep_report_cmd(
    folder: Annotated[Path, typer.Argument(help="a sweep folder written by shoal sweep")],
) -> None:
    """Write (again) the figures and report of a sweep folder."""
    if not (folder / "spec.yaml").is_file():
        _fail(f"{flat(str(folder), 160)}: not a sweep folder (no spec.yaml)")
    _sweep_report(folder)


def _search(run: Any, spec: Any, folder: Path, force: bool, jobs: int | None) -> dict:
    """Run a resumable search (``optimize`` or ``adversary``); Ctrl-C says what is kept."""
    try:
        return run(spec, folder, force=force, jobs=jobs,
                   log=lambda s: console.print(s, markup=False))  # fmt: skip
    except KeyboardInterrupt:
        err_console.print(
            f"interrupted: the evaluations made are kept in {folder}; the same command resumes",
            markup=False,
        )
        raise typer.Exit(EXIT_INTERRUPTED) from None


@app.command("optimize")
def optimize_cmd(
    spec_file: Annotated[
        str, typer.Argument(help="optimize spec YAML or a shipped example: " + OPTIMIZE_EXAMPLES)
    ],
    out: Annotated[
        Path | None, typer.Option(help="optimisation folder (default: optimize/<name>)")
    ] = None,
    jobs: Annotated[int, typer.Option(help="worker processes per evaluation")] = 1,
    force: Annotated[bool, typer.Option("--force", help="empty the folder first")] = False,
) -> None:
    """Tune scenario parameters with CMA-ES or Optuna (TPE, NSGA-II); every evaluation runs
    all the spec's seeds.

    Resumable: the same command in the same folder replays the stored evaluations and goes
    on. Writes best.yaml (a params: mapping) and result.json; with several objectives the
    Pareto front: pareto.csv, pareto.md, pareto.png and front/point-NN.yaml.
    """
    _need("optimize", "optimize", ("cma",))
    from shoal.studies.sweeps.optimize import load_optimize_spec, optimize
    from shoal.studies.sweeps.spec import builtin_sweeps

    examples = builtin_sweeps("optimize")
    if spec_file not in examples and not Path(spec_file).is_file():
        _fail(
            f"optimize spec {flat(spec_file, 120)}: no such file or shipped example (shipped: "
            f"{', '.join(examples)})"
        )
    spec = load_optimize_spec(spec_file)
    if spec.searcher != "cma":
        _need("optimize", "optimize", ("optuna",))
    folder = out or Path("optimize") / folder_name(spec.name)
    result = _search(optimize, spec, folder, force, jobs)
    if "front" in result:  # several objectives
        console.print(
            f"Pareto front: {len(result['front'])} of {result['evaluations']} evaluations "
            f"({', '.join(result['objectives'])}); the scenario's own values "
            f"{'on' if result['baseline']['on_front'] else 'not on'} it; table, figure and "
            f"one scenario per point in {folder}",
            markup=False,
        )
        return
    base, best = result["baseline"], result["best"]
    verdict = (
        "better than the baseline by more than the seed-to-seed spread"
        if result["significant"]
        else "NOT better than the baseline by more than the seed-to-seed spread"
    )
    console.print(
        f"baseline objective {base['objective']:.4g}; best {best['objective']:.4g} at "
        f"{best['values']}; improvement {result['improvement']:.4g} (spread "
        f"{result['seed_spread']:.3g}): {verdict}; best parameters in {folder / 'best.yaml'}",
        markup=False,
    )


@app.command("adversary")
def adversary_cmd(
    spec_file: Annotated[str, typer.Argument(help="adversary spec YAML or shipped example name")],
    out: Annotated[
        Path | None, typer.Option(help="study folder (default: adversary/<name>)")
    ] = None,
    jobs: Annotated[int, typer.Option(help="worker processes per evaluation")] = 1,
    force: Annotated[bool, typer.Option("--force", help="empty the folder first")] = False,
) -> None:
    """Search for the interferer that breaks the evasion (falsification): CMA-ES or TPE over
    the interferers' parameters, driving down the requirement's robustness over the spec's
    seeds; then the worst found on held-out seeds against the shipped strategies.

    Resumable like shoal optimize. Writes worst.yaml (a scenario), result.json and
    report/report.md (figures, an animation of the worst run).
    """
    from shoal.studies.sweeps.adversary import load_adversary_spec

    spec = load_adversary_spec(spec_file)
    _need("adversary", "optimize", ("cma",) if spec.searcher == "cma" else ("optuna",))
    from shoal.studies.sweeps.adversary import adversary

    folder = out or Path("adversary") / folder_name(spec.name)
    result = _search(adversary, spec, folder, force, jobs)
    entries = result["held_out"]["entries"]
    console.print(
        "held-out robustness (mean, min): "
        + "; ".join(f"{k} {v['mean']:.3g}, {v['min']:.3g}" for k, v in entries.items())
        + f"; worst case in {folder / 'worst.yaml'}, report in {folder / 'report'}",
        markup=False,
    )

def main() -> None:
    """Console entry point: the commands, with the error handling of the module docstring;
    Ctrl-C and SIGTERM stop a command at any moment (:mod:`shoal.sim.stopping`)."""
    stopping.requested = None
    stopping.hold_at_exit()
    stopping.install(stopping.interrupt_once)
    try:
        app()
    except KeyboardInterrupt:  # outside a command (while starting)
        if _debug_env():
            raise
        stopping.install(stopping.quit_now)
        err_console.print("interrupted", markup=False)
        sys.exit(EXIT_INTERRUPTED)
    except Exception as err:  # pragma: no cover - the group's handler catches a command's
        if _debug_env() or "--debug" in sys.argv[1:2]:
            raise
        code, message, hint = _classify(err)
        _print_error(message, hint)
        sys.exit(code)
    finally:  # ending: a signal now has nothing left to stop
        stopping.install(stopping.quit_now)
        stopping.forget_handled_interrupt()  # exit 130, not a SIGINT death (its docstring)
        # The interpreter's teardown would run the garbage collector over every object still
        # alive (numba's and pydantic's tables: hundreds of thousands), a few tenths of a
        # second of CPU after the command's work; frozen, they are left to the process's end.
        gc.freeze()


if __name__ == "__main__":
    main()
