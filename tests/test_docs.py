"""The documentation as a reader uses it: what README.md and docs/*.md name exists.

Every relative link resolves; every repository path and test named is there; every
``shoal.x.y`` name imports; every ``shoal ...`` command of a code block parses with the
current flags, its scenario and ``--set`` fields validate and its shipped study names load;
every ``python scripts/...`` / ``python benchmarks/...`` command names a script whose argument
parser takes its arguments (and, for ``evasion_at_scale.py``, variants it has); every Python
block imports names that exist and writes overrides its scenario takes; docs/metrics.md
names every metric the code has, and only those. The README's tour itself, with its effects,
is ``tests/test_tour.py``; the tables of docs/parameters.md, ``tests/test_params.py``.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import typer.main

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "benchmarks" / "peers.md"]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
COMMAND = re.compile(r"(PYTHONPATH=\S+ )?(shoal|python) ")

#: ``shoal.*`` names the docs quote that are labels written by the code, not import paths:
#: each with the file that writes it.
LABELS = {
    "shoal.Metrics": "src/shoal/view/export.py",  # the MCAP /metrics schema's title
    "shoal.ros.RemoteController": "src/shoal/ros/world.py",  # the controller's name in metrics.json
}
#: Placeholders of the docs' commands, as a reader fills them in.
PLACEHOLDERS = {"RUN_DIR": "runs/x", "FOLDER": "runs/x", "DIR": "runs/x", "D": "runs/x",
                "SCENARIO": "evasion", "FILE": "my.yaml", "K": "0", "N": "100", "L": "1",
                "T": "1", "R": "runs/r"}  # fmt: skip


def _where(path: Path, text: str, pos: int) -> str:
    return f"{path.relative_to(ROOT)}:{text[:pos].count(chr(10)) + 1}"


def _outside_fences(text: str) -> str:
    """``text`` with its fenced blocks blanked (line numbers kept)."""
    return FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)


def doc_commands() -> list[tuple[str, list[str]]]:
    """Every command line of the docs' shell blocks, as (where, argv): continuations joined,
    comments dropped, variables set earlier in the block expanded, ``nice``, environment
    assignments and heredoc bodies dropped, ``&&`` / ``|`` / ``>`` split."""
    out = []
    for path in DOCS:
        text = path.read_text()
        for m in FENCE.finditer(text):
            if m.group(1) not in ("bash", "") or (
                m.group(1) == "" and not COMMAND.match(m.group(2))
            ):
                continue  # a plain block that is not commands: output, a diagram
            where, env, cur, heredoc = _where(path, text, m.start()), {}, "", None
            for raw in m.group(2).splitlines():
                if heredoc is not None:
                    heredoc = None if raw.strip() == heredoc else heredoc
                    continue
                if h := re.search(r"<<'?(\w+)'?", raw):
                    heredoc = h.group(1)
                    continue
                cur += raw.rstrip()
                if cur.endswith("\\"):
                    cur = cur[:-1] + " "
                    continue
                line, cur = cur.strip(), ""
                if assign := re.fullmatch(r"(?:export )?(\w+)=(\"[^\"]*\"|\S*)", line):
                    env[assign.group(1)] = shlex.split(assign.group(2) or "''")[0]
                    continue
                argv = []
                for tok in shlex.split(line, comments=True):
                    var = re.fullmatch(r"\$(\w+)", tok)
                    argv.extend(shlex.split(env[var.group(1)]) if var and var.group(1) in env
                                else [tok])  # fmt: skip
                parts, skip = [[]], False
                for tok in argv:
                    if tok in ("&&", "||", "|", ";", "&", ">"):
                        parts.append([])
                        skip = tok == ">"  # the file written
                    elif not skip:
                        parts[-1].append(tok)
                    skip = skip and tok == ">"
                for words in parts:
                    while words and (words[0] == "nice" or re.match(r"\w+=", words[0])):
                        words = words[3:] if words[:2] == ["nice", "-n"] else words[1:]
                    if words:
                        out.append((where, words))
    return out


def inline_commands() -> list[tuple[str, list[str]]]:
    """The ``shoal ...`` commands quoted in the docs' prose (code spans), as (where, argv);
    ``a\\|b`` (a table's escaped alternatives) taken as ``a``."""
    out = []
    for path in DOCS:
        text = _outside_fences(path.read_text())
        for m in re.finditer(r"`(shoal [^`]+)`", text):
            line = re.sub(r"(\w+)\\\|\w+", r"\1", " ".join(m.group(1).split()))
            out.append((_where(path, text, m.start()), shlex.split(line)))
    return out


def _fill(argv: list[str]) -> list[str]:
    return [
        re.sub(r"(?<==)([A-Z])$", lambda m: PLACEHOLDERS[m.group(1)], PLACEHOLDERS.get(a, a))
        for a in argv
    ]


# -- links, paths and names ---------------------------------------------------------------------


def test_every_relative_link_resolves():
    broken = []
    for path in DOCS:
        text = path.read_text()
        for m in re.finditer(r"\]\(([^)\s]+)\)", text):
            target = m.group(1).split("#")[0]
            if target and not re.match(r"[a-z]+:", target) and not (path.parent / target).exists():
                broken.append(f"{_where(path, text, m.start())} -> {m.group(1)}")
    assert broken == []


def test_every_repository_path_and_test_named_exists():
    missing = []
    for path in DOCS:
        text = path.read_text()
        for m in re.finditer(r"(?<![\w/.-])((?:tests|scripts|benchmarks|docs)/[\w/.-]*\w)", text):
            name = m.group(1)
            if name != "tests/test_x.py" and not (ROOT / name).exists() and text[m.end()] != "<":
                missing.append(f"{_where(path, text, m.start())} {name}")
        for m in re.finditer(r"(?<![\w/.-])(shoal/[\w/]+\.py)", text):  # a file of the package
            if not (ROOT / "src" / m.group(1)).exists():
                missing.append(f"{_where(path, text, m.start())} {m.group(1)}")
        for m in re.finditer(r"(test_\w+\.py)::(\w+)", text):
            test = ROOT / "tests" / m.group(1)
            if not test.exists() or f"def {m.group(2)}(" not in test.read_text():
                missing.append(f"{_where(path, text, m.start())} {m.group(0)}")
    assert missing == []


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for part in parts[i:]:
            if not hasattr(obj, part):
                return False
            obj = getattr(obj, part)
        return True
    return False


def test_every_shoal_name_in_the_docs_imports():
    names = {}
    for path in DOCS:
        text = path.read_text()
        for m in re.finditer(r"(?<![\w/.])shoal(?:\.[A-Za-z_]\w*)+", text):
            names.setdefault(m.group(0), _where(path, text, m.start()))
    assert len(names) > 50  # the docs name the modules they describe
    for label, source in LABELS.items():
        assert label in names and f'"{label}"' in (ROOT / source).read_text()
    assert [f"{w} {n}" for n, w in names.items() if n not in LABELS and not _resolves(n)] == []


# -- commands -----------------------------------------------------------------------------------


@functools.cache
def _shoal_command():
    from shoal.cli import app

    return typer.main.get_command(app)


def _parse_shoal(argv: list[str]):
    """The click context of the command ``argv`` (``shoal`` dropped), parsed, not run."""
    cmd, name, parent, args = _shoal_command(), "shoal", None, argv
    while True:
        ctx = cmd.make_context(name, list(args), parent=parent)
        if not hasattr(cmd, "resolve_command"):
            return ctx
        name, cmd, args = cmd.resolve_command(ctx, [*ctx._protected_args, *ctx.args])
        parent = ctx


def _user_file(name: str | None) -> bool:
    """A scenario or spec file the reader writes (or an earlier command wrote)."""
    return name is not None and name.endswith(".yaml")


def _check_shoal(argv: list[str]) -> str | None:
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import check_world
    from shoal.studies.sweeps.adversary import load_adversary_spec
    from shoal.studies.sweeps.optimize import load_optimize_spec
    from shoal.studies.sweeps.spec import load_sweep_spec

    try:
        ctx = _parse_shoal(_fill(argv[1:]))
        p, command = ctx.params, ctx.command_path
        if command in ("shoal run", "shoal validate", "shoal ros launch", "shoal ros world"):
            scenario = p.get("scenario", p.get("file"))
            sets = list(p.get("set_") or [])
            sets += [f"{k}={p[k]}" for k in ("seed", "duration") if p.get(k) is not None]
            if not _user_file(scenario):
                check_world(load_scenario(scenario, sets))
        loaders = {"shoal sweep": load_sweep_spec, "shoal optimize": load_optimize_spec,
                   "shoal adversary": load_adversary_spec}  # fmt: skip
        if command in loaders and not _user_file(str(p["spec_file"])):
            loaders[command](p["spec_file"])
    except Exception as err:
        return f"{type(err).__name__}: {getattr(err, 'message', None) or err}"
    return None


def test_every_shoal_command_in_the_docs_parses_and_validates():
    commands = [(w, a) for w, a in doc_commands() if a[0] == "shoal" and "..." not in a]
    assert len(commands) > 60
    bad = [f"{w} {shlex.join(a)}: {e}" for w, a in commands if (e := _check_shoal(a))]
    # prose names a command and its flags without the arguments it needs
    inline = [(w, a) for w, a in inline_commands() if "..." not in a]
    assert len(inline) > 80
    unneeded = ("MissingParameter", "NoArgsIsHelp")
    bad += [f"{w} {shlex.join(a)}: {e}" for w, a in inline
            if (e := _check_shoal(a)) and not e.startswith(unneeded)]  # fmt: skip
    assert bad == []


def test_the_command_check_catches_a_stale_command():
    assert "No such option: --frob" in _check_shoal(["shoal", "run", "evasion", "--frob"])
    assert "controller.nope" in _check_shoal(
        ["shoal", "run", "evasion", "--set", "controller.nope=1"]
    )
    assert "nope" in _check_shoal(["shoal", "sweep", "nope"])
    assert _check_shoal(["shoal", "run", "forest", "--set", "world.forest.count=0"]) is None


def python_blocks() -> list[tuple[str, str]]:
    """The docs' Python: ``python`` blocks and the bodies of ``python - <<EOF`` heredocs."""
    out = []
    for path in DOCS:
        text = path.read_text()
        for m in FENCE.finditer(text):
            if m.group(1) == "python":
                out.append((_where(path, text, m.start()), m.group(2)))
            for h in re.finditer(r"python - <<'?(\w+)'?\n(.*?)^\1$", m.group(2), re.S | re.M):
                out.append((_where(path, text, m.start()), h.group(2)))
    return out


def _check_python(code: str) -> list[str]:
    """What a Python block names that is not there: ``from shoal... import`` names, and the
    ``--set``-style overrides it writes as string constants, on the scenario it loads."""
    import ast

    from shoal.sim.scenario import load_scenario

    tree, bad = ast.parse(code), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module.split(".")[0] == "shoal":
            module = importlib.import_module(node.module)
            bad += [f"{node.module}.{a.name}" for a in node.names if not hasattr(module, a.name)]
    loads = [n.args[0].value for n in ast.walk(tree) if isinstance(n, ast.Call) and n.args
             and isinstance(n.args[0], ast.Constant) and isinstance(n.args[0].value, str)
             and getattr(n.func, "id", getattr(n.func, "attr", "")).endswith(
                 ("load_scenario", "Env"))]  # fmt: skip
    for node in ast.walk(tree):
        value = node.value if isinstance(node, ast.Constant) else None
        if isinstance(value, str) and re.fullmatch(r"[a-z_]+(\.\w+)+=\S+", value):
            try:
                load_scenario(loads[0] if loads else "evasion", [value])
            except Exception as err:
                bad.append(str(err))
    return bad


def test_every_python_block_in_the_docs_names_what_exists():
    blocks = python_blocks()
    assert len(blocks) > 10
    assert [f"{w}: {e}" for w, code in blocks for e in _check_python(code)] == []
    assert _check_python('load_scenario("shock50", ["interferers.0.pauses=[1.0]"])') != []


#: Run in one subprocess (the scripts' imports stay out of the test process): for each
#: (script, argv), the argument parser's verdict without running the script.
_PARSE_SCRIPTS = r"""
import argparse, contextlib, io, json, os, runpy, sys
class Parsed(BaseException):
    pass
def parse_args(self, args=None, namespace=None):
    raise Parsed(vars(original(self, args, namespace)))
original = argparse.ArgumentParser.parse_args
argparse.ArgumentParser.parse_args = parse_args
verdicts = []
for script, argv in json.load(sys.stdin):
    sys.argv, err = [script, *argv], io.StringIO()
    sys.path.insert(0, os.path.dirname(script))
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            runpy.run_path(script, run_name="__main__")
        verdicts.append("ran without parsing arguments")
    except Parsed as parsed:
        kept = ("variants", "set", "scenario")
        verdicts.append({k: v for k, v in parsed.args[0].items() if k in kept})
    except SystemExit:
        verdicts.append(err.getvalue().strip().splitlines()[-1])
    sys.path.pop(0)
print(json.dumps(verdicts))
"""


def test_every_script_command_in_the_docs_parses():
    commands = [
        (w, a[1], _fill(a[2:]))
        for w, a in doc_commands()
        if a[0] == "python" and len(a) > 1 and re.match(r"(scripts|benchmarks)/\w+\.py$", a[1])
    ]
    assert len(commands) > 60
    assert [f"{w} {s}" for w, s, _ in commands if not (ROOT / s).exists()] == []
    # parsed by hand, not by argparse: calibration_grid.py takes d,k1C,k1S triples
    by_hand = {"scripts/calibration_grid.py", "scripts/tracker_lag.py"}
    for w, s, argv in commands:
        if s == "scripts/calibration_grid.py":
            assert all(len(x.split(",")) == 3 for x in argv), w
        if s == "scripts/tracker_lag.py":
            assert argv == [], w
    todo = [(s, a) for _, s, a in commands if s not in by_hand]
    res = subprocess.run(
        [sys.executable, "-c", _PARSE_SCRIPTS], input=json.dumps(todo), capture_output=True,
        text=True, cwd=ROOT, timeout=300,
        env={**os.environ, "PYTHONPATH": f"{ROOT / 'src'}:{ROOT / 'benchmarks'}"},
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    verdicts = json.loads(res.stdout.strip().splitlines()[-1])
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import evasion_at_scale
    finally:
        sys.path.pop(0)
    from shoal.sim.scenario import load_scenario

    known = {*evasion_at_scale.VARIANTS, *evasion_at_scale.MUST_SHOW_VARIANTS}
    bad = []
    rows = [c for c in commands if c[1] not in by_hand]
    for (w, s, argv), verdict in zip(rows, verdicts, strict=True):
        if not isinstance(verdict, dict):
            bad.append(f"{w} {s} {shlex.join(argv)}: {verdict}")
            continue
        if s.endswith("evasion_at_scale.py"):
            bad += [f"{w}: no variant {v}" for v in verdict["variants"] if v not in known]
            try:
                load_scenario(verdict["scenario"], verdict["set"])
            except Exception as err:
                bad.append(f"{w}: {err}")
    assert bad == []


# -- tables -------------------------------------------------------------------------------------


def _rows(text: str) -> list[str]:
    """The backticked names of a table's first column."""
    return [n for cell in re.findall(r"^\| ((?:`\w[\w.]*`(?:, )?)+) \|", text, re.M)
            for n in re.findall(r"`([\w.]+)`", cell)]  # fmt: skip


def test_the_metrics_doc_names_every_metric_and_only_those():
    from shoal.sim.metrics import METRICS, SERIES
    from shoal.sim.scenario import load_scenario
    from shoal.sim.simulate import run

    keys, series = set(), set(SERIES)
    everything = f"record.metrics=[{','.join(METRICS)}]"
    for name in ("forest", "faults"):  # static obstacles; faults
        result = run(load_scenario(name, ["duration=1", everything]))
        keys |= set(result.metrics)
        series |= set(result.timeseries)
    doc = (ROOT / "docs" / "metrics.md").read_text()
    named = set(re.findall(r"`(\w+)`", doc))
    # the run's own fields beside its metrics (docs/outputs.md, metrics.json)
    keys -= {"status", "shoal_version", "scenario", "seed", "steps_run", "steps_total",
             "wall_time_s"}  # fmt: skip
    assert sorted(keys - named) == []
    assert sorted(series - named - {"time", "step"}) == []
    assert sorted(set(_rows(doc)) - keys) == []
    assert all(f"`{name}` plug-in metric" in doc for name in METRICS)
