"""Bad-input campaign against the ``shoal`` command line.

Generates malformed inputs (scenario files with wrong types, NaN/inf, booleans for numbers,
huge and negative numbers, deep nesting, alias bombs, duplicate keys, binary garbage, huge
strings and path-traversal names; ``--set`` overrides; command-line flags; odd files and run
folders), runs the CLI on each in a subprocess with a timeout and classifies the outcome:

* ``rejected``: exit 2, one or two lines on stderr, no traceback (the wanted answer to bad
  input);
* ``accepted``: exit 0; a run's outputs are then checked (states finite, folder inside the
  case's own folder);
* ``traceback``: a Python traceback was printed;
* ``hang``: the command ran past the timeout;
* ``nonsense``: exit 0 for an input that must be refused (NaN, inf, a boolean for a number,
  a duplicate key, ...), non-finite numbers in a run's outputs, or output outside its folder;
* ``failed``: exit 1 (a run that failed instead of a rejection of its input);
* ``messy``: any other exit code, or a rejection of more than two lines.

Prints the counts and every failing input; exits 1 if any input is in a failing class
(everything but ``rejected`` and ``accepted``). Accepted runs are kept short: generated
scenarios have at most a few agents and last a second or two.

Usage::

    python scripts/fuzz_inputs.py --count 500 --seed 0 --timeout 30 [--jobs 4] [--keep DIR]

The CLI runs from this checkout's ``src`` (``python -m shoal.cli``). Before the campaign one
short run compiles the kernels (cached), so that the first accepted runs do not time out.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import itertools
import os
import random
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"

#: The outcome classes, the failing ones last.
GOOD = ("rejected", "accepted")
BAD = ("traceback", "hang", "nonsense", "failed", "messy")


@dataclass
class Case:
    """One generated input.

    Attributes
    ----------
    kind : str
        ``file`` (a mutated scenario file), ``yaml`` (a hostile document or file), ``set``
        (``--set`` overrides) or ``flag`` (command-line flags and odd paths).
    label : str
        What the input is, for the report.
    argv : list of str
        The arguments after ``shoal``, paths relative to the case's work folder.
    files : dict
        Files to create in the work folder (relative name -> bytes).
    special : list of str
        Odd files to create: ``fifo:NAME``, ``sparse:NAME:BYTES``, ``dir:NAME``,
        ``runfolder:NAME:KIND`` (a broken run folder).
    must_reject : bool
        Whether exit 0 is nonsense (the input holds something that is never valid).
    """

    kind: str
    label: str
    argv: list[str]
    files: dict[str, bytes] = field(default_factory=dict)
    special: list[str] = field(default_factory=list)
    must_reject: bool = False


@dataclass
class Outcome:
    """The classified result of one case: ``verdict`` (a class of the module docstring),
    ``code`` (exit status, None on a hang) and ``detail`` (stderr's first lines or the
    failed check)."""

    case: Case
    verdict: str
    code: int | None
    detail: str


# -- the inputs -------------------------------------------------------------------------------

BASE_EXPLICIT: dict[str, Any] = {
    "name": "fuzz",
    "seed": 1,
    "duration": 1.0,
    "swarm": {
        "positions": [[0.0, 0.0, 3.0], [3.0, 0.0, 3.0], [0.0, 3.0, 3.0]],
        "vehicle": {"model": "tracker", "max_speed": 2.0, "max_acceleration": 2.0},
    },
    "interferers": [{"strategy": "pursue_nearest", "start": [-15.0, 0.0, 3.0]}],
}
BASE_GENERATOR: dict[str, Any] = {
    "name": "fuzz-gen",
    "duration": 1.0,
    "swarm": {"n": 5, "generator": {"kind": "disc", "min_spacing": 2.5, "center": [0, 0, 3]}},
    "interferers": [
        {
            "strategy": "waypoints",
            "start": [20.0, 0.0, 3.0],
            "waypoints": [[0.0, 0.0, 3.0]],
            "speed": 1.5,
        }
    ],
}

NAN, INF = float("nan"), float("inf")
#: Values that are never valid anywhere (NaN and inf).
NEVER = [NAN, INF, -INF]
#: Values that are wrong for most fields: wrong types, absurd magnitudes, signs.
WRONG: list[Any] = [
    True,
    False,
    None,
    1e300,
    -1e300,
    1e-300,
    -1,
    0,
    -0.0,
    10**30,
    -(10**30),
    2**63,
    "abc",
    "",
    "1e400",
    "nan",
    "-inf",
    [],
    {},
    [1, 2],
    {"a": 1},
    "x" * 5000,
    "[bold]x[/]",
    "../../../etc",
]
#: YAML texts of ``--set`` values.
SET_VALUES = [
    ".nan",
    ".inf",
    "-.inf",
    "true",
    "false",
    "1e300",
    "-1",
    "0",
    "[]",
    "{}",
    "null",
    "[[.nan, 0, 0]]",
    "[[0, 0, true]]",
    "'[/]'",
    "[/]",
    "!!binary AAAA",
    "&a [*a]",
    "2024-02-30",
    "0x" + "f" * 40,
    "1" * 5000,
    "{a: 1, a: 2}",
    "[" * 100 + "]" * 100,
    "!!python/object:os.system x",
    "\x01\x7f",
    "'" + "y" * 3000 + "'",
]
GARBAGE_KEYS = ["[/]", "a..b", ".", "swarm.positions.0", "x" * 300, "swarm.n.x", "[bold]k[/]"]


def _leaf_paths(value: Any, path: tuple = ()) -> list[tuple[tuple, Any]]:
    """(path, value) of every leaf of a dumped scenario; paths of dict keys and list indices."""
    if isinstance(value, dict):
        out = []
        for k, v in value.items():
            out.extend(_leaf_paths(v, (*path, k)))
        return out
    if isinstance(value, list) and value:
        out = []
        for k, v in enumerate(value):
            out.extend(_leaf_paths(v, (*path, k)))
        return out
    return [(path, value)]


def _set_path(doc: Any, path: tuple, value: Any) -> None:
    node = doc
    for k, nxt in itertools.pairwise(path):
        if isinstance(node, dict):
            if k not in node or not isinstance(node[k], dict | list):
                node[k] = [] if isinstance(nxt, int) else {}
            node = node[k]
        else:
            while len(node) <= k:
                node.append({} if not isinstance(nxt, int) else [])
            node = node[k]
    last = path[-1]
    if isinstance(node, list):
        while len(node) <= last:
            node.append(None)
    node[last] = value


def _resolved(base: dict[str, Any]) -> dict[str, Any]:
    sys.path.insert(0, str(SRC))
    from shoal.scenario import Scenario

    return Scenario.from_dict(base).model_dump(mode="json")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _dump(doc: Any) -> bytes:
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True).encode()


def _bad_value(rng: random.Random, original: Any, plausible: bool) -> tuple[Any, bool]:
    """A replacement for ``original`` (a small one of its type if ``plausible``) and whether
    it must be refused."""
    r = 1.0 if plausible else rng.random()
    if r < 0.25:
        return rng.choice(NEVER), True
    if r < 0.75:
        value = rng.choice(WRONG)
        return value, isinstance(value, bool) and _is_number(original)
    if _is_number(original):  # a plausible value: small, so that an accepted run stays short
        value = rng.choice([rng.randint(1, 10), round(rng.uniform(0.1, 10.0), 3)])
        return value, False
    return rng.choice(["x", 1, 0.5, "world", "disc"]), False


def _file_case(rng: random.Random, leaves: dict[str, list]) -> Case:
    which = rng.choice(["explicit", "generator"])
    base = copy.deepcopy(BASE_EXPLICIT if which == "explicit" else BASE_GENERATOR)
    never: dict[tuple, bool] = {}  # per path: does its last value make the file invalid?
    labels = []
    plausible = rng.random() < 0.3  # only plausible values: many of these are accepted and run
    for _ in range(rng.randint(1, 3)):
        path, original = rng.choice(leaves[which])
        value, bad = _bad_value(rng, original, plausible)
        _set_path(base, path, value)
        never = {p: b for p, b in never.items() if p[: len(path)] != path}  # overwritten
        never[path] = bad
        labels.append(f"{'.'.join(map(str, path))}={_short(value)}")
    must = any(never.values())
    if not plausible and rng.random() < 0.15:  # a structural change on top
        edit = rng.choice(["unknown", "drop_swarm", "section_scalar", "list_top"])
        labels.append(edit)
        if edit == "unknown":
            base[rng.choice(["swarm", "params", "radio"])] = {"typo_field": 1}
        elif edit == "drop_swarm":
            base.pop("swarm", None)
        elif edit == "section_scalar":
            base[rng.choice(["timing", "sensing", "record"])] = rng.choice([1, "x", [1]])
        else:
            base = [base]
    out = rng.choice(["validate", "run"])
    argv = ["validate", "s.yaml"] if out == "validate" else ["run", "s.yaml", "--out", "out"]
    return Case("file", "; ".join(labels), argv, {"s.yaml": _dump(base)}, must_reject=must)


def _yaml_case(rng: random.Random) -> Case:
    kind = rng.choice(
        [
            "deep",
            "laughs",
            "duplicate",
            "binary",
            "latin1",
            "long_name",
            "traversal",
            "nul",
            "top_list",
            "empty",
            "recursive",
            "tags",
            "huge_int",
            "sparse",
            "fifo",
            "dir",
            "devzero",
            "missing",
            "long_line",
        ]
    )
    ok = _dump(BASE_EXPLICIT).decode()
    argv = ["validate", "s.yaml"] if rng.random() < 0.6 else ["run", "s.yaml", "--out", "out"]
    files: dict[str, bytes] = {}
    special: list[str] = []
    must = True
    if kind == "deep":
        depth = rng.choice([40, 100, 500, 999])
        files["s.yaml"] = (ok + "description: " + "[" * depth + "]" * depth + "\n").encode()
    elif kind == "laughs":
        text = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
        prev = "a"
        for c in "bcdefghi":
            text += f"{c}: &{c} [" + ",".join([f"*{prev}"] * 9) + "]\n"
            prev = c
        files["s.yaml"] = (text + "name: *i\n").encode()
    elif kind == "duplicate":
        key = rng.choice(["duration: 2.0", "seed: 3", "name: again"])
        files["s.yaml"] = (ok + key + "\n").encode()
    elif kind == "binary":
        files["s.yaml"] = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 4096)))
    elif kind == "latin1":
        files["s.yaml"] = (ok + "description: caf\xe9\n").encode("latin-1")
    elif kind == "long_name":
        files["s.yaml"] = (ok.replace("name: fuzz", "name: " + "n" * 100_000)).encode()
    elif kind == "traversal":
        name = rng.choice(["../../../x", "/etc/x", "a/b", "..", ".", "~", "x\\..\\y", "[/]"])
        files["s.yaml"] = ok.replace("name: fuzz", f"name: '{name}'").encode()
        argv = ["run", "s.yaml", "--duration", "0.3"]  # no --out: the name makes the folder
        must = False
    elif kind == "nul":
        files["s.yaml"] = (ok + "description: a\x00b\n").encode()
    elif kind == "top_list":
        files["s.yaml"] = rng.choice([b"- 1\n- 2\n", b"42\n", b"'text'\n", b"!!set {a, b}\n"])
    elif kind == "empty":
        files["s.yaml"] = rng.choice([b"", b"\n", b"# only a comment\n", b"---\n"])
    elif kind == "recursive":
        files["s.yaml"] = (ok + "description: &r [1, *r]\n").encode()
    elif kind == "tags":
        tag = rng.choice(["!!python/object:os.system x", "!!binary AAAA", "2024-02-30"])
        files["s.yaml"] = (ok + f"description: {tag}\n").encode()
    elif kind == "huge_int":
        files["s.yaml"] = ok.replace("seed: 1", "seed: " + "9" * 6000).encode()
    elif kind == "sparse":
        special.append("sparse:s.yaml:17825792")
    elif kind == "fifo":
        special.append("fifo:s.yaml")
    elif kind == "dir":
        special.append("dir:s.yaml")
    elif kind == "devzero":
        argv = [argv[0], "/dev/zero", *argv[2:]]
    elif kind == "missing":
        argv = [argv[0], "no-such-file.yaml", *argv[2:]]
    else:  # long_line
        files["s.yaml"] = (ok + "description: " + "z" * 2_000_000 + "\nbad: [\n").encode()
    return Case("yaml", kind, argv, files, special, must_reject=must)


def _set_case(rng: random.Random, leaves: dict[str, list]) -> Case:
    sets, labels = [], []
    never: dict[str, bool] = {}
    for _ in range(rng.randint(1, 2)):
        if rng.random() < 0.2:
            key = rng.choice(GARBAGE_KEYS)
        else:
            path, _ = rng.choice(leaves["builtin"])
            key = ".".join(map(str, path))
            if key.startswith("params.") and rng.random() < 0.5:
                key = key.removeprefix("params.")  # the shorthand
        value = rng.choice(SET_VALUES)
        never = {k: b for k, b in never.items() if not k.startswith(key)}  # overwritten
        never[key] = value in (".nan", ".inf", "-.inf", "[[.nan, 0, 0]]", "{a: 1, a: 2}")
        sets += ["--set", f"{key}={value}"]
        labels.append(f"{_short(key)}={_short(value)}")
    argv = (
        ["validate", "evasion", *sets]
        if rng.random() < 0.5
        else ["run", "evasion", "--duration", "1", "--out", "out", *sets]
    )
    return Case("set", "; ".join(labels), argv, must_reject=any(never.values()))


FLAG_CASES: list[tuple[list[str], list[str], bool]] = [
    *[(["run", "--duration", v, "--out", "out"], [], v in ("inf", "nan", "-inf"))
      for v in ("inf", "nan", "-inf", "0", "-1", "1e308", "abc", "1e-300", "")],
    *[(["run", "--seed", v, "--duration", "0.5", "--out", "out"], [], False)
      for v in ("-1", str(2**64), "abc", "1.5")],
    *[(["run", "--threads", v, "--duration", "0.5", "--out", "out"], [], False)
      for v in ("0", "-1", "1000000", "abc")],
    (["run", "--duration", "0.5", "--out", "afile/sub"], ["file:afile"], False),
    (["run", "--duration", "0.5", "--out", "afile"], ["file:afile"], False),
    (["run", "--duration", "0.5", "--out", ""], [], False),
    (["run", "--duration", "0.5", "--out", "trunc"], ["runfolder:trunc:metrics"], False),
    (["plot", "missing"], [], False),
    (["plot", "afile"], ["file:afile"], False),
    (["plot", "empty"], ["dir:empty"], False),
    (["plot", "trunc"], ["runfolder:trunc:metrics"], False),
    (["plot", "trunc"], ["runfolder:trunc:agents"], False),
    (["plot", "trunc"], ["runfolder:trunc:zero"], False),
    (["metrics", "trunc"], ["runfolder:trunc:metrics"], False),
    (["reproduce", "--out", "afile"], ["file:afile"], False),
    (["reproduce", "--seeds", "0"], [], False),
    (["reproduce", "--duration-scale", "nan"], [], False),
    (["reproduce", "--duration-scale", "2"], [], False),
    (["reproduce", "--only", "no-such-experiment", "--out", "rep"], [], False),
    (["nope"], [], False),
    (["run", "--bogus"], [], False),
    (["validate"], [], False),
    (["validate", "evasion", "--set"], [], False),
    (["run", "no-such-scenario"], [], False),
    (["validate", "x" * 5000], [], False),
    (["validate", "a\x01b"], [], False),
]  # fmt: skip


def _flag_case(rng: random.Random) -> Case:
    argv, special, must = rng.choice(FLAG_CASES)
    return Case("flag", " ".join(_short(a, 40) for a in argv), list(argv), {}, list(special), must)


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value) if not isinstance(value, str) else value
    return text if len(text) <= limit else text[: limit - 3] + "..."


def generate(count: int, seed: int) -> list[Case]:
    """``count`` cases drawn with ``seed``: about 40 % mutated files, 20 % hostile YAML,
    25 % ``--set`` overrides and 15 % flags."""
    rng = random.Random(seed)
    leaves = {
        "explicit": _leaf_paths(_resolved(BASE_EXPLICIT)),
        "generator": _leaf_paths(_resolved(BASE_GENERATOR)),
    }
    sys.path.insert(0, str(SRC))
    from shoal.scenario import load_scenario

    leaves["builtin"] = _leaf_paths(load_scenario("evasion").model_dump(mode="json"))
    cases = []
    for _ in range(count):
        r = rng.random()
        if r < 0.40:
            cases.append(_file_case(rng, leaves))
        elif r < 0.60:
            cases.append(_yaml_case(rng))
        elif r < 0.85:
            cases.append(_set_case(rng, leaves))
        else:
            cases.append(_flag_case(rng))
    return cases


# -- running and judging ---------------------------------------------------------------------


def prepare(case: Case, root: Path) -> Path:
    """Create the case's folder ``root`` (the work folder is ``root / "work"``) and files."""
    work = root / "work"
    work.mkdir(parents=True)
    for name, data in case.files.items():
        (work / name).write_bytes(data)
    for spec in case.special:
        kind, name, *rest = spec.split(":")
        path = work / name
        if kind == "fifo":
            os.mkfifo(path)
        elif kind == "sparse":
            with open(path, "wb") as f:
                f.truncate(int(rest[0]))
        elif kind == "dir":
            path.mkdir()
        elif kind == "file":
            path.write_text("not a folder\n")
        elif kind == "runfolder":
            _broken_run_folder(path, rest[0])
    return work


def _broken_run_folder(path: Path, what: str) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.mkdir()
    (path / "scenario.yaml").write_text("# resolved\nname: x\n")
    if what == "metrics":
        (path / "metrics.json").write_text('{"status": "compl')
        (path / "agents.parquet").write_bytes(b"PAR1")
    elif what == "agents":
        (path / "metrics.json").write_text('{"status": "complete", "metrics": {}}\n')
        (path / "agents.parquet").write_bytes(b"PAR1garbage")
    else:  # zero: a run folder of no recorded step
        (path / "metrics.json").write_text('{"status": "complete", "metrics": {}}\n')
        cols = {c: pa.array([], type=pa.float64()) for c in ("x", "y", "z", "vx", "vy", "vz")}
        table = pa.table({"time": pa.array([], pa.float64()), "step": pa.array([], pa.int64()),
                          "agent": pa.array([], pa.int32()), **cols,
                          "mode": pa.array([], pa.int8())})  # fmt: skip
        pq.write_table(table, path / "agents.parquet")
        pq.write_table(table.drop_columns(["mode"]), path / "interferers.parquet")


def check_outputs(case: Case, root: Path) -> str | None:
    """Why an accepted run's outputs are nonsense, or None: a run folder inside the work
    folder, a complete ``metrics.json``, finite states in the tables."""
    work = root / "work"
    if sorted(p.name for p in root.iterdir()) != ["work"]:
        return f"wrote outside its folder: {sorted(p.name for p in root.iterdir())}"
    if case.argv[0] != "run":
        return None
    if "--out" in case.argv:
        folder = work / case.argv[case.argv.index("--out") + 1]
    else:
        runs = list((work / "runs").glob("*")) if (work / "runs").is_dir() else []
        if len(runs) != 1:
            return f"no single run folder under runs/ ({[p.name for p in runs]})"
        folder = runs[0]
    import json

    import numpy as np
    import pyarrow.parquet as pq

    try:
        meta = json.loads((folder / "metrics.json").read_text())
        if meta.get("status") != "complete":
            return f"metrics.json status {meta.get('status')!r}"
        for table in ("agents", "interferers"):
            path = folder / f"{table}.parquet"
            if not path.exists():
                continue
            t = pq.read_table(path)
            for col in ("x", "y", "z", "vx", "vy", "vz"):
                if not np.all(np.isfinite(t.column(col).to_numpy())):
                    return f"{table}.parquet: non-finite {col}"
    except (OSError, ValueError, KeyError) as err:
        return f"outputs unreadable: {type(err).__name__}: {err}"
    return None


def classify(case: Case, code: int | None, stderr: str, stdout: str, root: Path) -> Outcome:
    """The outcome class of a finished (or timed out: ``code`` None) case."""
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    head = " | ".join(lines[:3])[:300]
    if code is None:
        return Outcome(case, "hang", None, "timed out")
    if "Traceback (most recent call last)" in stderr + stdout:
        tail = [ln for ln in stderr.splitlines() if ln.strip()][-1:] or [""]
        return Outcome(case, "traceback", code, tail[0][:300])
    if code == 0:
        if case.must_reject:
            return Outcome(case, "nonsense", code, "accepted an input that must be refused")
        problem = check_outputs(case, root)
        if problem is not None:
            return Outcome(case, "nonsense", code, problem)
        return Outcome(case, "accepted", code, "")
    if code == 2 and 1 <= len(lines) <= 2:
        return Outcome(case, "rejected", code, head)
    if code == 1:
        return Outcome(case, "failed", code, head)
    return Outcome(case, "messy", code, f"{len(lines)} lines: {head}")


def run_case(case: Case, timeout: float, keep: Path | None, index: int) -> Outcome:
    """Run one case in a subprocess (a fresh folder, this checkout's ``src`` first on the
    path) and classify it."""
    base = Path(tempfile.mkdtemp(prefix=f"shoal-fuzz-{index:04d}-"))
    root = base / "case"
    try:
        work = prepare(case, root)
        path = os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        env = {**os.environ, "PYTHONPATH": path, "SHOAL_DEBUG": "", "COLUMNS": "200"}
        try:
            proc = subprocess.run(
                [sys.executable, "-m", "shoal.cli", *case.argv],
                cwd=work,
                env=env,
                capture_output=True,
                timeout=timeout,
                stdin=subprocess.DEVNULL,
            )
            code, out, err = proc.returncode, proc.stdout, proc.stderr
        except subprocess.TimeoutExpired as exc:
            code, out, err = None, exc.stdout or b"", exc.stderr or b""
        outcome = classify(
            case, code, err.decode("utf-8", "replace"), out.decode("utf-8", "replace"), root
        )
        if keep is not None and outcome.verdict in BAD:
            shutil.copytree(root, keep / f"{index:04d}-{outcome.verdict}", symlinks=True)
        return outcome
    finally:
        shutil.rmtree(base, ignore_errors=True)


def run_case_in_process(case: Case, index: int = 0) -> Outcome:
    """Run one case through the CLI in this process (typer's test runner; no timeout, so
    only for inputs known to be quick) and classify it like :func:`run_case`."""
    import traceback

    from typer.testing import CliRunner

    from shoal.cli import app

    base = Path(tempfile.mkdtemp(prefix=f"shoal-fuzz-{index:04d}-"))
    root = base / "case"
    here = os.getcwd()
    try:
        work = prepare(case, root)
        os.chdir(work)
        with contextlib.suppress(KeyError):
            del os.environ["SHOAL_DEBUG"]
        result = CliRunner().invoke(app, case.argv, catch_exceptions=True)
        os.chdir(here)
        stderr = result.stderr
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            stderr += "Traceback (most recent call last):\n" + "".join(
                traceback.format_exception(result.exception)
            )
        return classify(case, result.exit_code, stderr, result.stdout, root)
    finally:
        os.chdir(here)
        shutil.rmtree(base, ignore_errors=True)


def warm_up(timeout: float = 900) -> None:
    """One short run, so that the compiled kernels are cached before the campaign."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PYTHONPATH": str(SRC)}
        subprocess.run(
            [sys.executable, "-m", "shoal.cli", "run", "--duration", "0.5", "--out", "w"],
            cwd=tmp,
            env=env,
            capture_output=True,
            timeout=timeout,
            check=False,
        )


def report(outcomes: list[Outcome]) -> str:
    """The counts, by class and by kind, and every failing input."""
    counts = Counter(o.verdict for o in outcomes)
    lines = [f"{len(outcomes)} inputs: " + ", ".join(f"{k} {counts[k]}" for k in GOOD + BAD)]
    for kind in ("file", "yaml", "set", "flag"):
        mine = Counter(o.verdict for o in outcomes if o.case.kind == kind)
        if mine:
            lines.append(f"  {kind:5s} " + ", ".join(f"{k} {v}" for k, v in sorted(mine.items())))
    failing = [o for o in outcomes if o.verdict in BAD]
    if failing:
        lines.append("failing inputs:")
    for o in failing:
        lines.append(f"  [{o.verdict}] exit {o.code} {o.case.kind}: {o.case.label}")
        lines.append(f"      argv: {_short(' '.join(o.case.argv), 200)}")
        lines.append(f"      {o.detail}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Generate, run, classify, report; 1 if any input ended in a failing class."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=500, help="number of inputs")
    parser.add_argument("--seed", type=int, default=0, help="seed of the generator")
    parser.add_argument("--timeout", type=float, default=30.0, help="per input, seconds")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="in parallel")
    parser.add_argument("--keep", type=Path, default=None, help="copy failing cases here")
    args = parser.parse_args(argv)
    cases = generate(args.count, args.seed)
    warm_up()
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        outcomes = list(
            pool.map(lambda ic: run_case(ic[1], args.timeout, args.keep, ic[0]), enumerate(cases))
        )
    print(report(outcomes))
    return 1 if any(o.verdict in BAD for o in outcomes) else 0


if __name__ == "__main__":
    sys.exit(main())
