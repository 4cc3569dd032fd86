"""Stops at random moments against real ``shoal`` processes: the campaigns of docs/outputs.md.

    python scripts/stop_campaign.py signals --trials 20      # SIGINT and SIGTERM, 0-10 s
    python scripts/stop_campaign.py sigkill --trials 20      # kill -9 mid-run, then --resume
    python scripts/stop_campaign.py double --trials 20       # two runs started on one folder
    python scripts/stop_campaign.py sweepkill --trials 10    # kill -9 of a sweep
    python scripts/stop_campaign.py sweepstop --trials 10    # SIGINT/SIGTERM of a sweep
    python scripts/stop_campaign.py cost                     # what a checkpoint costs

Each trial runs the command line (``python -m shoal.cli``, from this checkout's ``src``) in a
subprocess of a fresh folder under ``--work`` (a temporary folder by default) and checks:

* ``signals``: ``run``, ``sweep`` and ``validate`` commands get SIGINT or SIGTERM at a
  uniformly random moment 0-10 s after the process started; wanted: exit 130, no traceback,
  at most two lines on stderr, a truthful folder (nothing, or ``interrupted`` with a
  checkpoint when a step ran, every part whole and as ``progress.json`` says). A signal that
  lands before the process ran shoal's first line (its SIGTERM handler not yet installed: the
  interpreter itself is starting) is counted apart; so is one after the command ended.
* ``sigkill``: a run at default settings is killed with SIGKILL at a random moment of its
  simulation, then resumed (``--resume``); wanted: the resumed folder equals an uninterrupted
  run's, every table bit for bit and ``metrics.json`` but the wall time.
* ``double``: two identical runs start on one folder at the same moment; wanted: one
  finishes, the other is refused in one line naming the first one's pid, the folder complete
  and whole.
* ``sweepkill``: a sweep of two workers is killed with SIGKILL once its workers run; wanted:
  none of its processes (the workers, the resource tracker) alive 5 s later.
* ``sweepstop``: a recorded sweep of two workers (chunks of several runs each, run one after
  the other) gets SIGINT or SIGTERM, sent to its process or to its whole process group (as a
  terminal's Ctrl-C or a batch scheduler's stop does), at a random moment once a run of a
  chunk in flight has finished; wanted: exit 130, no traceback, at most two lines on stderr,
  ``status.json`` ``interrupted``, a row for every run whose folder said ``complete`` before
  the signal, every run folder truthful, no process left; then the same command finishes and
  its rows equal those of the sweep run without a stop (all but ``wall_time_s``).

Prints one line per trial and the counts; exits 1 when a trial fails. Scenarios are small
(``evasion``, 3 agents) so that the campaigns fit a shared machine.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
ENV = {**os.environ, "PYTHONPATH": str(SRC), "SHOAL_DEBUG": "", "PYTHONUNBUFFERED": "1"}
sys.path.insert(0, str(SRC))

from shoal.sim.stopping import alive, catches, descendants  # noqa: E402


def _default_signals() -> None:
    """In the child before it runs: Ctrl-C's default disposition, whatever this campaign
    inherited (a background job of a shell starts with SIGINT ignored, and an ignored signal
    stays ignored across exec: the command would rightly leave it so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def shoal(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "shoal.cli", *args], preexec_fn=_default_signals,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, **kw,
    )  # fmt: skip


def badly_stopped(rc: int, out: str, err: str) -> str | None:
    """What is wrong with how a signalled command ended (exit 130, no traceback, at most two
    lines on stderr), or None."""
    if rc != 130:
        return f"rc {rc}"
    if "Traceback" in err or "Traceback" in out:
        return "traceback"
    if len(err.strip().splitlines()) > 2:
        return f"{len(err.strip().splitlines())} lines on stderr: {err.strip()[-300:]}"
    return None


def truthful(folder: Path) -> str | None:
    """Why a stopped run's folder is not truthful, or None."""
    from shoal.sim.recording import PROGRESS, verify_tables

    if not folder.exists():
        return None
    if not (folder / "metrics.json").exists():
        extra = {p.name for p in folder.iterdir()} - {".lock", "scenario.yaml"}
        return f"no metrics.json but {sorted(extra)}" if extra else None
    doc = json.loads((folder / "metrics.json").read_text())
    if doc.get("status") not in ("interrupted", "complete"):
        return f"status {doc.get('status')}"
    if doc["status"] == "interrupted" and doc.get("steps_run", 0) > 0:
        if not (folder / "checkpoint.pkl").exists():
            return "interrupted after a step, no checkpoint"
    if (folder / PROGRESS).exists():
        problem = verify_tables(folder)
        if problem:
            return problem
        done = json.loads((folder / PROGRESS).read_text())["steps_complete"]
        if done > doc.get("steps_run", 0):
            return f"progress {done} past steps_run {doc.get('steps_run')}"
    return None


# -- signals ------------------------------------------------------------------------------------


def _sweep_spec(work: Path) -> Path:
    spec = work / "spec.yaml"
    spec.write_text("name: s\nscenario: evasion\nset: [duration=5]\nseeds: 12\nchunk: 1\n")
    return spec


def signals(args) -> Counter:
    rng = random.Random(args.seed)
    work = args.work
    spec = _sweep_spec(work)
    counts: Counter = Counter()
    trials = [(sig, k) for sig in (signal.SIGINT, signal.SIGTERM) for k in range(args.trials)]
    for sig, k in trials:
        kind = rng.choices(["run", "sweep", "validate"], [0.7, 0.15, 0.15])[0]
        folder = work / f"sig-{sig.name}-{k}"
        argv = {
            "run": ["run", "evasion", "--duration", "3000", "--out", str(folder)],
            "sweep": ["sweep", str(spec), "--out", str(folder), "--jobs", "2", "--no-report"],
            "validate": ["validate", "evasion", "--quiet"],
        }[kind]
        delay = rng.uniform(0, 10)
        start = time.monotonic()
        proc = shoal(*argv)
        time.sleep(max(0.0, start + delay - time.monotonic()))
        if proc.poll() is not None:
            verdict = "ended before the signal"
        else:
            early = not catches(proc.pid)
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=300)
            problem = None
            if early:
                verdict = "before shoal's first line"
            elif proc.returncode == 0 and "Traceback" not in err:
                # the command had finished its work: the interpreter was ending, past the
                # point where Python runs signal handlers
                verdict = "ended before the signal"
            else:
                problem = badly_stopped(proc.returncode, out, err)
                if problem is None and kind == "run":
                    problem = truthful(folder)
                verdict = "ok" if problem is None else f"FAIL {problem}"
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
        counts[(sig.name, verdict.split(" ")[0] if verdict.startswith("FAIL") else verdict)] += 1
        print(f"{sig.name} {kind:8s} at {delay:5.2f} s: {verdict}", flush=True)
        shutil.rmtree(folder, ignore_errors=True)
    return counts


# -- sigkill ------------------------------------------------------------------------------------

RUN = ["run", "evasion", "--duration", "60"]


def same_folders(a: Path, b: Path) -> str | None:
    """'' ... None when the run folders hold equal tables and metrics (but the wall time)."""
    import numpy as np

    from shoal.sim.recording import TABLES, read_table

    for name in TABLES:
        x, y = read_table(a, name), read_table(b, name)
        if x.schema != y.schema or x.num_rows != y.num_rows:
            return f"{name}: {x.num_rows} vs {y.num_rows} rows"
        for col in x.column_names:
            u, v = x.column(col).to_numpy(), y.column(col).to_numpy()
            if not np.array_equal(u, v, equal_nan=u.dtype.kind == "f"):
                return f"{name}.{col} differs"
    ma, mb = (json.loads((f / "metrics.json").read_text()) for f in (a, b))
    for m in (ma, mb):
        m.pop("wall_time_s", None)
    return None if ma == mb else "metrics.json differs"


def sigkill(args) -> Counter:
    rng = random.Random(args.seed)
    work = args.work
    ref = work / "reference"
    start = time.monotonic()
    proc = shoal(*RUN, "--out", str(ref))
    proc.communicate()
    wall = time.monotonic() - start
    sim = json.loads((ref / "metrics.json").read_text())["wall_time_s"]
    print(f"reference run: {wall:.1f} s, of which simulating {sim:.1f} s", flush=True)
    counts: Counter = Counter()
    for k in range(args.trials):
        folder = work / f"kill-{k}"
        proc = shoal(*RUN, "--out", str(folder))
        deadline = time.monotonic() + 300
        while not (folder / "metrics.json").exists() and time.monotonic() < deadline:
            time.sleep(0.005)
        delay = rng.uniform(0.0, sim)
        time.sleep(delay)
        if proc.poll() is not None:
            counts["ended before the kill"] += 1
            print(f"kill {k}: ended before the kill at {delay:.2f} s", flush=True)
            continue
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        doc = json.loads((folder / "metrics.json").read_text())
        had = (folder / "checkpoint.pkl").exists()
        if doc.get("status") == "complete":  # killed while the process was exiting
            counts["ended before the kill"] += 1
            print(f"kill {k}: the run had completed at {delay:.2f} s", flush=True)
            shutil.rmtree(folder, ignore_errors=True)
            continue
        res = shoal(*RUN, "--out", str(folder), "--resume")
        _, err = res.communicate()
        if res.returncode != 0:
            verdict = f"FAIL resume rc {res.returncode}: {err.strip()[:200]}"
        else:
            diff = same_folders(folder, ref)
            verdict = "resumed, bit-identical" if diff is None else f"FAIL {diff}"
        counts[verdict if not verdict.startswith("FAIL") else "FAIL"] += 1
        print(
            f"kill {k} at {delay:.2f} s ({doc.get('status')}, checkpoint {had}): {verdict}",
            flush=True,
        )
        shutil.rmtree(folder, ignore_errors=True)
    return counts


# -- double starts ------------------------------------------------------------------------------


def double(args) -> Counter:
    from shoal.sim.runs import folder_problem, run_status

    counts: Counter = Counter()
    for k in range(args.trials):
        folder = args.work / f"double-{k}"
        a, b = shoal(*RUN, "--out", str(folder)), shoal(*RUN, "--out", str(folder))
        (_, ea), (_, eb) = a.communicate(), b.communicate()
        rcs = sorted([(a.returncode, ea, b.pid), (b.returncode, eb, a.pid)])
        refused = rcs[1]
        problem = None
        if rcs[0][0] != 0:
            problem = f"the winner exited {rcs[0][0]}: {rcs[0][1].strip()[:160]}"
        elif refused[0] != 2 or f"pid {refused[2]}" not in refused[1]:
            problem = f"no refusal naming the pid: rc {refused[0]}, {refused[1].strip()[:160]}"
        elif len(refused[1].strip().splitlines()) != 1:
            problem = "the refusal is not one line"
        elif run_status(folder)["status"] != "complete" or folder_problem(folder):
            problem = f"corrupt folder: {folder_problem(folder)}"
        verdict = "one refused, folder whole" if problem is None else f"FAIL {problem}"
        counts[verdict if problem is None else "FAIL"] += 1
        print(f"double {k}: {verdict}", flush=True)
        shutil.rmtree(folder, ignore_errors=True)
    return counts


# -- sweep kills --------------------------------------------------------------------------------


def sweepkill(args) -> Counter:
    rng = random.Random(args.seed)
    spec = _sweep_spec(args.work)
    counts: Counter = Counter()
    for k in range(args.trials):
        folder = args.work / f"sweep-{k}"
        proc = shoal("sweep", str(spec), "--out", str(folder), "--jobs", "2", "--no-report")
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(descendants(proc.pid)) < 3:
            time.sleep(0.01)
        time.sleep(rng.uniform(0, 3))
        kids = descendants(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        time.sleep(5)
        left = [p for p in kids if alive(p)]
        verdict = f"{len(kids)} children, none left after 5 s" if not left else f"FAIL {left}"
        counts["none left" if not left else "FAIL"] += 1
        print(f"sweep kill {k}: {verdict}", flush=True)
        for p in left:
            os.kill(p, signal.SIGKILL)
        proc.communicate()
        shutil.rmtree(folder, ignore_errors=True)
    return counts


def _chunked_spec(work: Path) -> Path:
    spec = work / "chunked.yaml"
    spec.write_text(
        "name: c\nscenario: evasion\nset: [duration=4]\nseeds: 24\nchunk: 6\n"
        "ensemble: false\nrecord: true\n"
    )
    return spec


def _complete_runs(folder: Path) -> set[int]:
    done = set()
    for doc in (folder / "runs").glob("*/metrics.json"):
        try:
            if json.loads(doc.read_text()).get("status") == "complete":
                done.add(int(doc.parent.name))
        except (OSError, ValueError):  # being written
            continue
    return done


def _row_differences(got, wanted) -> str:
    """What differs between a rerun's rows and the uninterrupted sweep's: the runs missing or
    extra, the runs whose rows differ with their columns, each failed run's error."""
    g = {r["run"]: r for r in got.to_pylist()}
    w = {r["run"]: r for r in wanted.to_pylist()}
    out = [f"missing runs {sorted(w.keys() - g.keys())}"] if w.keys() - g.keys() else []
    out += [f"extra runs {sorted(g.keys() - w.keys())}"] if g.keys() - w.keys() else []
    for run in sorted(g.keys() & w.keys()):
        cols = [c for c in w[run] if g[run].get(c) != w[run][c]]
        if cols:
            out.append(f"run {run} differs in {', '.join(cols[:6])}")
        if g[run].get("status") == "failed":
            out.append(f"run {run} failed: {str(g[run].get('error'))[:200]}")
    if not out and got.schema != wanted.schema:
        out.append("the same values, other column types or order")
    return "; ".join(out) or "rows equal"


def sweepstop(args) -> Counter:
    from shoal.studies.sweeps import read_runs

    rng = random.Random(args.seed)
    spec = _chunked_spec(args.work)
    cmd = ("sweep", str(spec), "--jobs", "2", "--no-report")
    ref = args.work / "sweep-ref"
    proc = shoal(*cmd, "--out", str(ref))
    proc.communicate()
    wanted = read_runs(ref).drop_columns(["wall_time_s"])
    counts: Counter = Counter()
    for k in range(args.trials):
        sig = rng.choice([signal.SIGINT, signal.SIGTERM])
        group = rng.random() < 0.5
        folder = args.work / f"sweepstop-{k}"
        proc = shoal(*cmd, "--out", str(folder), start_new_session=True)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not _complete_runs(folder):
            time.sleep(0.01)
        time.sleep(rng.uniform(0, 1.5))
        finished = _complete_runs(folder)
        kids = descendants(proc.pid)
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        out, err = proc.communicate(timeout=300)
        time.sleep(1)
        problem = None
        if proc.returncode == 0:
            problem = "ended before the signal" if len(finished) == 24 else "exit 0"
        elif problem := badly_stopped(proc.returncode, out, err):
            pass
        elif json.loads((folder / "status.json").read_text())["state"] != "interrupted":
            problem = "status.json not interrupted"
        elif missing := finished - set(read_runs(folder).column("run").to_pylist()):
            problem = f"finished runs without a row: {sorted(missing)}"
        elif left := [p for p in kids if alive(p)]:
            problem = f"processes left: {left}"
        else:
            for run in sorted((folder / "runs").iterdir()):
                problem = problem or truthful(run)
        if problem is None:
            again = shoal(*cmd, "--out", str(folder))
            again.communicate()
            got = read_runs(folder).drop_columns(["wall_time_s"])
            if again.returncode != 0 or not got.equals(wanted):
                problem = f"the rerun: rc {again.returncode}, {_row_differences(got, wanted)}"
        how = f"{sig.name} to the {'group' if group else 'process'}"
        kept = len(finished)
        verdict = f"ok ({kept} finished runs kept)" if problem is None else f"FAIL {problem}"
        counts["ok" if problem is None else "FAIL"] += 1
        print(f"sweep stop {k}, {how}: {verdict}", flush=True)
        shutil.rmtree(folder, ignore_errors=True)
    return counts


# -- the cost of checkpoints --------------------------------------------------------------------


def cost(args) -> Counter:
    """Time one checkpoint of ``open-flock`` at ``--n`` agents and 100 steps of it, in one
    process: the share of the run's time a checkpoint every max(100 steps, 10 s) costs."""
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import Simulation, _checkpoint

    for n in args.n:
        sc = load_scenario("open-flock", [f"swarm.n={n}", "swarm.generator.kind=disc"])
        folder = args.work / f"cost-{n}"
        folder.mkdir()
        sim = Simulation(sc, events=True, out_dir=folder)
        for _ in range(10):
            sim.step()
        t0 = time.perf_counter()
        for _ in range(100):
            sim.step()
        steps = time.perf_counter() - t0
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            _checkpoint(folder, sim)
            times.append(time.perf_counter() - t0)
        ckpt = min(times)
        size = (folder / "checkpoint.pkl").stat().st_size
        interval = max(steps, 10.0)
        print(
            f"N = {n}: one checkpoint {ckpt * 1e3:.0f} ms ({size / 1e6:.1f} MB); 100 steps "
            f"{steps:.2f} s; a checkpoint every max(100 steps, 10 s) costs "
            f"{100 * ckpt / (interval + ckpt):.1f} % of the run's time",
            flush=True,
        )
        shutil.rmtree(folder, ignore_errors=True)
    return Counter()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    campaigns = ["signals", "sigkill", "double", "sweepkill", "sweepstop", "cost"]
    ap.add_argument("campaign", choices=campaigns)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--n", type=int, nargs="*", default=[100, 1000])
    args = ap.parse_args()
    tmp = None
    if args.work is None:
        tmp = tempfile.mkdtemp(prefix="shoal-stops-")
        args.work = Path(tmp)
    args.work.mkdir(parents=True, exist_ok=True)
    try:
        counts = globals()[args.campaign](args)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    for key, n in sorted(counts.items(), key=str):
        print(f"{n:4d}  {key}")
    return 1 if any("FAIL" in str(k) for k in counts) else 0


if __name__ == "__main__":
    sys.exit(main())
