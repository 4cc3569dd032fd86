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

The families: ``file``, ``yaml``, ``set``, ``flag`` (the command line's inputs); ``folder``
(damaged and hostile run and sweep folders: a file swapped for a link to ``/dev/zero`` or a
pipe, truncated, emptied, deleted or foreign parts, checkpoints and metrics of the wrong
type, under ``run``, ``run --resume``, ``export``, ``plot`` and ``sweep``); ``concurrent``
(a folder whose lock another process holds); ``signal`` (SIGINT or SIGTERM at a random
moment from shoal's first line: exit 130 without a traceback, or a finished command);
``viewer`` (the flags of ``animate``, ``plot`` and ``export``); ``onboard`` (hostile
arguments to ``SwarmController.step``, in this process: one ValueError naming the argument,
or a finite reference with every bad reading counted) and ``wire`` (hostile ROS messages to
the node's callbacks and its control step, in this process: dropped and counted, or a finite
reference).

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
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"

#: The outcome classes, the failing ones last.
GOOD = ("rejected", "accepted", "interrupted")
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
    #: ``signal`` cases: (signal name, seconds after shoal's first line)
    signal_at: tuple[str, float] | None = None
    #: ``onboard`` and ``wire`` cases: the seed of the in-process input
    seed: int = 0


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
    from shoal.sim.scenario import Scenario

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


# -- the families where the users are --------------------------------------------------------

#: A run's ``--set`` overrides of the folder families (the prepared folders' scenario).
RUN_SET = ["--duration", "1", "--set", "record.chunk_steps=3"]
#: How a prepared run folder is damaged: (label, special, must the command refuse).
DAMAGES = [
    ("metrics.json -> /dev/zero", "zero:R/metrics.json", True),
    ("scenario.yaml -> /dev/zero", "zero:R/scenario.yaml", True),
    ("progress.json -> /dev/zero", "zero:R/progress.json", True),
    ("checkpoint.pkl -> /dev/zero", "zero:R/checkpoint.pkl", True),
    ("metrics.json a fifo", "fifo:R/metrics.json", True),
    ("progress.json a fifo", "fifo:R/progress.json", True),
    ("truncated part", "truncate:R/agents.parquet/part-000001.parquet", True),
    ("emptied part", "empty:R/agents.parquet/part-000000.parquet", True),
    ("deleted part", "delete:R/agents.parquet/part-000001.parquet", True),
    ("deleted table", "rmtree:R/timeseries.parquet", True),
    ("foreign part", "write:R/agents.parquet/part-xyz.parquet:x", True),
    ("garbage scenario.yaml", "write:R/scenario.yaml:\xff\xfe\x00garbage", True),
    ("metrics.json a list", "write:R/metrics.json:[1, 2]", False),
    ("metrics.json without metrics", 'write:R/metrics.json:{"status": "complete"}', True),
    ("checkpoint a pickled list", "pickle:R/checkpoint.pkl", True),
    ("progress.json a list", "write:R/progress.json:[1]", True),
    ("progress.json steps -1", 'write:R/progress.json:{"steps_complete": -1, "parts": {}}', True),
    ("whole", "", False),
]
FOLDER_COMMANDS = [
    ["run", "evasion", *RUN_SET, "--out", "R"],
    ["run", "evasion", *RUN_SET, "--out", "R", "--resume"],
    ["export", "R", "--to", "mcap"],
    ["plot", "R"],
    ["sweep", "spec.yaml", "--out", "R", "--no-report", "--jobs", "1"],
]
SPEC = b"name: s\nscenario: evasion\nset: [duration=1]\n"


def _folder_case(rng: random.Random) -> Case:
    kind = rng.choice(["complete", "interrupted"])
    label, damage, must = rng.choice(DAMAGES)
    argv = list(rng.choice(FOLDER_COMMANDS))
    must = _must_refuse(argv, kind, label, damage, must)
    special = [f"runfolder:R:{kind}"] + ([damage] if damage else [])
    files = {"spec.yaml": SPEC} if argv[0] == "sweep" else {}
    return Case("folder", f"{kind} folder, {label}: {' '.join(argv[:2])}", argv, files,
                special, must)  # fmt: skip


def _must_refuse(argv: list[str], kind: str, label: str, damage: str, damaging: bool) -> bool:
    """Whether the command must refuse the prepared folder: it reads the damaged file, or
    the folder is no place for it whole."""
    resume = "--resume" in argv
    if label == "metrics.json a list" and argv[0] == "run":
        return False  # an unreadable status: refused, or a resume that starts over, whole
    if argv[0] == "sweep" or (argv[0] == "run" and (kind == "interrupted") != resume):
        return True  # a run folder is no sweep folder; nothing to resume / a partial run
    if "checkpoint" in damage:
        return damaging and resume
    if "progress.json" in damage and resume:
        return False  # the checkpoint knows its parts; progress.json is written anew
    if label == "metrics.json without metrics" and argv[0] != "run":
        return False  # the viewers need no summary
    if label == "metrics.json a list":
        # a run: an unreadable status (a resume without a checkpoint starts over, whole);
        # the viewers refuse it
        return argv[0] != "run"
    return damaging


def _concurrent_case(rng: random.Random) -> Case:
    argv = rng.choice(
        [["run", "evasion", *RUN_SET, "--out", "R"],
         ["sweep", "spec.yaml", "--out", "R", "--no-report", "--jobs", "1"]]
    )  # fmt: skip
    return Case("concurrent", f"{argv[0]} while another process holds the lock", argv,
                {"spec.yaml": SPEC}, ["lock:R"], True)  # fmt: skip


def _signal_case(rng: random.Random) -> Case:
    argv = rng.choice(
        [["run", "evasion", "--duration", "30", "--out", "R"],
         ["validate", "evasion", "--quiet"], ["scenarios"],
         ["sweep", "spec.yaml", "--out", "S", "--no-report", "--jobs", "1"]]
    )  # fmt: skip
    sig, at = rng.choice(["SIGINT", "SIGTERM"]), round(rng.uniform(0, 4), 3)
    return Case("signal", f"{sig} at {at} s: {argv[0]}", argv, {"spec.yaml": SPEC}, [],
                False, (sig, at))  # fmt: skip


VIEWER_VALUES = ["nan", "inf", "-inf", "-1", "0", "1e300", "abc", "", "2", "0.5", "1e-300"]


def _viewer_case(rng: random.Random) -> Case:
    cmd = rng.choice(["animate", "plot", "export"])
    argv = [cmd, "R"]
    must = False
    if cmd == "animate":
        argv += ["--out", rng.choice(["a.gif", "a.mp4", "a.txt", "nodir/a.gif"])]
        must |= argv[-1] in ("a.txt", "nodir/a.gif")
        for flag in rng.sample(["--speed", "--trail", "--fps", "--width", "--from", "--to"],
                               rng.randint(1, 2)):  # fmt: skip
            value = rng.choice(VIEWER_VALUES)
            argv += [flag, value]
            must |= value in ("nan", "inf", "-inf", "abc", "")
            must |= value == "1e300" and flag in ("--speed", "--fps", "--width")
            must |= flag in ("--speed", "--fps", "--width") and value in ("-1", "0", "1e-300")
            must |= flag == "--trail" and value == "-1"
            must |= flag == "--width" and value in ("2", "0.5")
        # without a real rendering flag choice these stay cheap: 10 frames
    elif cmd == "plot":
        argv += rng.choice([[], ["--out", "figs"], ["--out", "nodir/x/y"]])
    else:
        to = rng.choice(["mcap", "rosbag1", "rosbag2", "csv", "", "mcap;rm"])
        argv += ["--to", to]
        must |= to not in ("mcap", "rosbag1", "rosbag2")
        if rng.random() < 0.5:
            events = rng.choice(["mode,send", "nope", "", "mode,,", "[bold]x"])
            argv += ["--events", events]
            must |= events in ("nope", "[bold]x")
        if rng.random() < 0.3:
            argv += ["--out", rng.choice(["x.mcap", "nodir/x.mcap"])]
            must |= argv[-1] == "nodir/x.mcap"
    return Case("viewer", " ".join(argv), argv, {}, ["runfolder:R:complete"], must)


def generate(count: int, seed: int, families: str = "all") -> list[Case]:
    """``count`` cases drawn with ``seed``. ``families`` ``"cli"``: the command line's inputs
    only (about 40 % mutated files, 20 % hostile YAML, 25 % ``--set`` overrides and 15 %
    flags); ``"all"`` (default): those for 35 % of the cases, the other families (module
    docstring) for the rest: folders 12 %, concurrent 3 %, signals 5 %, viewers 10 %, the
    onboard API 20 % and the ROS wire 15 %; ``"inproc"``: the onboard API and the ROS wire
    only, half each."""
    rng = random.Random(seed)
    if families == "all":
        return [_any_case(rng, k) for k in range(count)]
    if families == "inproc":  # the onboard API and the ROS wire only (in this process)
        kinds = ("onboard", "wire")
        return [Case(kinds[k % 2], f"{kinds[k % 2]} input {k}", [], seed=rng.randrange(2**31))
                for k in range(count)]  # fmt: skip
    return _cli_cases(rng, count)


def _any_case(rng: random.Random, index: int) -> Case:
    r = rng.random()
    if r < 0.35:
        return _cli_cases(random.Random(rng.random()), 1)[0]
    for share, make in ((0.47, _folder_case), (0.50, _concurrent_case), (0.55, _signal_case),
                        (0.65, _viewer_case)):  # fmt: skip
        if r < share:
            return make(rng)
    kind = "onboard" if r < 0.85 else "wire"
    return Case(kind, f"{kind} input {index}", [], seed=rng.randrange(2**31))


_LEAVES: dict[str, list] = {}


def _leaves() -> dict[str, list]:
    if not _LEAVES:
        _LEAVES["explicit"] = _leaf_paths(_resolved(BASE_EXPLICIT))
        _LEAVES["generator"] = _leaf_paths(_resolved(BASE_GENERATOR))
        sys.path.insert(0, str(SRC))
        from shoal.sim.scenario import load_scenario

        _LEAVES["builtin"] = _leaf_paths(load_scenario("evasion").model_dump(mode="json"))
    return _LEAVES


def _cli_cases(rng: random.Random, count: int) -> list[Case]:
    leaves = _leaves()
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
            path.unlink(missing_ok=True)
            os.mkfifo(path)
        elif kind == "sparse":
            with open(path, "wb") as f:
                f.truncate(int(rest[0]))
        elif kind == "dir":
            path.mkdir()
        elif kind == "file":
            path.write_text("not a folder\n")
        elif kind == "runfolder" and rest[0] in ("complete", "interrupted"):
            shutil.copytree(_templates()[rest[0]], path)
        elif kind == "runfolder":
            _broken_run_folder(path, rest[0])
        elif kind == "zero":
            path.unlink(missing_ok=True)
            path.symlink_to("/dev/zero")
        elif kind == "truncate":
            data = path.read_bytes()
            path.write_bytes(data[: len(data) // 2])
        elif kind == "empty":
            path.write_bytes(b"")
        elif kind == "delete":
            path.unlink()
        elif kind == "rmtree":
            shutil.rmtree(path)
        elif kind == "write":
            path.unlink(missing_ok=True)
            path.write_bytes(":".join(rest).encode("latin-1").decode("unicode_escape")
                             .encode("latin-1"))  # fmt: skip
        elif kind == "pickle":
            import pickle

            path.write_bytes(pickle.dumps([1, 2, 3]))
    return work


_TEMPLATES: dict[str, Path] = {}


def _templates() -> dict[str, Path]:
    """A complete and an interrupted run folder of ``evasion`` with :data:`RUN_SET` (built
    once per process), which the folder families copy and damage."""
    if not _TEMPLATES:
        sys.path.insert(0, str(SRC))
        from shoal.sim.scenario import load_scenario
        from shoal.sim.simulate import run

        root = Path(tempfile.mkdtemp(prefix="shoal-fuzz-templates-"))
        sc = load_scenario("evasion", ["duration=1", "record.chunk_steps=3"])
        run(sc, root / "complete")

        def stop(k: int, n: int) -> None:
            if k == 5:
                raise KeyboardInterrupt

        with contextlib.suppress(KeyboardInterrupt):
            run(sc, root / "interrupted", progress=stop)
        for name in ("complete", "interrupted"):
            (root / name / ".lock").unlink(missing_ok=True)
            _TEMPLATES[name] = root / name
    return _TEMPLATES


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
    if case.signal_at is not None and code == 130:
        if 1 <= len(lines) <= 2:
            return Outcome(case, "interrupted", code, head)
        return Outcome(case, "messy", code, f"{len(lines)} lines: {head}")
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


def _holder(folder: Path, env: dict) -> subprocess.Popen:
    """A process holding ``folder``'s writer lock until it is killed."""
    code = (
        "import sys, time; from shoal.sim.runs import hold_folder\n"
        f"with hold_folder({str(folder)!r}):\n    print('held', flush=True); time.sleep(600)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env)
    proc.stdout.readline()
    return proc


def _run_cli(case: Case, work: Path, env: dict, timeout: float):
    """(exit code or None on a hang, stdout, stderr) of the case's command; a ``signal``
    case gets its signal at its moment after shoal's first line."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "shoal.cli", *case.argv], cwd=work, env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
        # Ctrl-C's default disposition, whatever this campaign inherited (a background job
        # starts with SIGINT ignored, and the command rightly keeps an ignored signal so)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        if case.signal_at is not None:
            name, at = case.signal_at
            deadline = time.monotonic() + timeout
            from shoal.sim.stopping import catches

            while proc.poll() is None and not catches(proc.pid):
                if time.monotonic() > deadline:
                    break
                time.sleep(0.001)
            time.sleep(at)
            if proc.poll() is None:
                proc.send_signal(getattr(signal, name))
        out, err = proc.communicate(timeout=timeout)
        return proc.returncode, out, err
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        return None, out, err


def run_case(case: Case, timeout: float, keep: Path | None, index: int) -> Outcome:
    """Run one case in a subprocess (a fresh folder, this checkout's ``src`` first on the
    path; ``onboard`` and ``wire`` cases in this process) and classify it."""
    if case.kind in ("onboard", "wire"):
        return run_in_process(case)
    base = Path(tempfile.mkdtemp(prefix=f"shoal-fuzz-{index:04d}-"))
    root = base / "case"
    holders = []
    try:
        work = prepare(case, root)
        path = os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        env = {**os.environ, "PYTHONPATH": path, "SHOAL_DEBUG": "", "COLUMNS": "200"}
        for spec in case.special:
            if spec.startswith("lock:"):
                holders.append(_holder(work / spec.split(":", 1)[1], env))
        code, out, err = _run_cli(case, work, env, timeout)
        if holders and code == 2 and f"pid {holders[0].pid}" not in err.decode("utf-8", "replace"):
            err += b"\n(the refusal does not name the holder's pid)"
        outcome = classify(
            case, code, err.decode("utf-8", "replace"), out.decode("utf-8", "replace"), root
        )
        if keep is not None and outcome.verdict in BAD:
            shutil.copytree(root, keep / f"{index:04d}-{outcome.verdict}", symlinks=True)
        return outcome
    finally:
        for h in holders:
            h.kill()
            h.wait()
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


# -- the onboard API and the ROS wire, in this process ---------------------------------------

_ARGUMENT = r"^(odometry|perception|inbox)[\w.\[\]]*: "
BAD_FLOATS = [NAN, INF, -INF]
BAD_MESSAGES = [
    ("origin 1.5", dict(origin=1.5)), ("present 2", dict(present=2)),
    ("present 'no'", dict(present="no")), ("info of 2", dict(info=(1.0, 2.0))),
    ("timestamp nan", dict(timestamp=NAN)), ("sender True", dict(sender=True)),
    ("origin 1e12", dict(origin=10**12)), ("info nan", dict(info=(1.0, NAN, 0.0))),
    ("sender -3", dict(sender=-3)), ("timestamp inf", dict(timestamp=INF)),
]  # fmt: skip


def _onboard_input(rng: random.Random):
    """(what, expect, build): expect one of ``misuse``, ``reading``, ``fault``, ``valid``;
    ``build()`` gives (controller, odometry, perception, inbox, previous output or None)."""
    import numpy as np

    from shoal.boundary import Message, Odometry, Perception
    from shoal.onboard.controller import SwarmController

    n = rng.randint(0, 6)
    n_agents = rng.choice([None, n + 1, n + 4])
    ids = np.arange(1, n + 1, dtype=np.int64)
    rel = np.array([[rng.uniform(-12, 12) for _ in range(3)] for _ in range(n)]).reshape(-1, 3)
    vel = np.array([[rng.uniform(-3, 3) for _ in range(3)] for _ in range(n)]).reshape(-1, 3)
    intr = np.array([[rng.uniform(-15, 15) for _ in range(3)]
                     for _ in range(rng.randint(0, 2))]).reshape(-1, 3)  # fmt: skip
    fields: dict[str, Any] = dict(
        time=1.0, neighbor_ids=ids, neighbor_positions=rel,
        neighbor_velocities=vel if rng.random() < 0.5 else None, interferer_positions=intr,
        obstacle_positions=np.array([[2.0, 0.0, 0.0]]) if rng.random() < 0.3 else None,
        gnss_position=np.zeros(3) if rng.random() < 0.3 else None,
    )  # fmt: skip
    pos, v = np.zeros(3), np.zeros(3)
    inbox: list[Any] = [Message(1, 1, 0.5, True)] if n_agents is None or n_agents > 1 else []
    r = rng.random()
    what, expect = "valid", "valid"
    if r < 0.3:
        expect = "misuse"
        what, change = rng.choice([
            ("float ids", dict(neighbor_ids=ids.astype(float) + 0.0 if n else np.array([1.0]))),
            ("complex ids", dict(neighbor_ids=np.array([1 + 0j] * max(n, 1)))),
            ("bool ids", dict(neighbor_ids=np.array([True] * max(n, 1)))),
            ("positions (k, 2)", dict(neighbor_positions=np.zeros((max(n, 1), 2)))),
            ("a position too many", dict(neighbor_positions=np.zeros((n + 1, 3)))),
            ("velocities too few", dict(neighbor_velocities=np.zeros((n + 1, 3)))),
            ("time a string", dict(time="1.0")), ("time True", dict(time=True)),
            ("signals too many", dict(neighbor_signals=np.zeros(n + 2, np.int8))),
            ("gnss (2,)", dict(gnss_position=np.zeros(2))),
            ("interferers (k, 4)", dict(interferer_positions=np.zeros((1, 4)))),
            ("inbox a string", "inbox"), ("inbox holds a dict", "inbox-item"),
            ("odometry (2,)", "odometry"), ("odometry of objects", "odometry-obj"),
        ])  # fmt: skip
        if change == "inbox":
            inbox = "alarm"  # type: ignore[assignment]
        elif change == "inbox-item":
            inbox = [{"sender": 1}]
        elif change == "odometry":
            pos = np.zeros(2)
        elif change == "odometry-obj":
            pos = np.array([None, 1, 2], dtype=object)
        else:
            fields.update(change)
    elif r < 0.75:
        expect = "reading"
        for _ in range(rng.randint(1, 3)):
            kind = rng.choice(["rel", "vel", "own id", "outside", "negative", "twice", "intr",
                               "obstacle", "gnss", "message"])  # fmt: skip
            if kind in ("rel", "vel", "own id", "outside", "negative", "twice") and n == 0:
                kind = "message"
            k = rng.randrange(max(n, 1))
            if kind == "rel":
                fields["neighbor_positions"] = fields["neighbor_positions"].copy()
                fields["neighbor_positions"][k, rng.randrange(3)] = rng.choice(BAD_FLOATS)
            elif kind == "vel":
                nv = fields["neighbor_velocities"]
                nv = vel.copy() if nv is None else nv.copy()
                nv[k, rng.randrange(3)] = rng.choice(BAD_FLOATS)
                fields["neighbor_velocities"] = nv
            elif kind in ("own id", "outside", "negative", "twice"):
                new = fields["neighbor_ids"].copy()
                other = int(new[(k + 1) % n]) if n > 1 else 0
                new[k] = {"own id": 0, "outside": (n_agents or 2**31) + 3, "negative": -2,
                          "twice": other}[kind]  # fmt: skip
                fields["neighbor_ids"] = new
            elif kind == "intr":
                fields["interferer_positions"] = np.vstack(
                    [fields["interferer_positions"], [[rng.choice(BAD_FLOATS), 0.0, 0.0]]]
                )
            elif kind == "obstacle":
                fields["obstacle_positions"] = np.array([[0.0, rng.choice(BAD_FLOATS), 0.0]])
            elif kind == "gnss":
                fields["gnss_position"] = np.array([rng.choice(BAD_FLOATS), 0.0, 0.0])
            else:
                _, change = rng.choice(BAD_MESSAGES)
                inbox = [*inbox, Message(**{**dict(sender=1, origin=1, timestamp=0.6,
                                                   present=True, info=None), **change})]
            what = kind if what == "valid" else f"{what}, {kind}"
    elif r < 0.9:
        expect = "fault"
        what, change = rng.choice([
            ("own position nan", "pos"), ("own velocity inf", "vel"), ("time nan", "tnan"),
            ("time inf", "tinf"), ("time backwards", "tback"), ("time far ahead", "tahead"),
        ])  # fmt: skip
        if change == "pos":
            pos = np.array([NAN, 0.0, 0.0])
        elif change == "vel":
            v = np.array([0.0, INF, 0.0])
        elif change == "tnan":
            fields["time"] = NAN
        elif change == "tinf":
            fields["time"] = INF
        elif change == "tahead":  # beyond clock_jump (60 s) after the first step's 0.9 s
            fields["time"] = rng.choice([1e9, 61.0, 1e300])
        else:
            fields["time"] = 0.5

    def build():
        ctrl = SwarmController(0, n_agents=n_agents)
        before = ctrl.step(Odometry(np.zeros(3), np.zeros(3)),
                           Perception(time=0.9, interferer_positions=np.zeros((0, 3))), [])
        return ctrl, Odometry(pos, v), Perception(**fields), inbox, before  # fmt: skip

    return what, expect, build


def _onboard_outcome(case: Case) -> Outcome:
    import re

    import numpy as np

    rng = random.Random(case.seed)
    what, expect, build = _onboard_input(rng)
    case.label = f"onboard {expect}: {what}"
    ctrl, odo, perception, inbox, before = build()
    try:
        out = ctrl.step(odo, perception, inbox)
    except ValueError as err:
        if expect == "misuse" and re.match(_ARGUMENT, str(err)) and "\n" not in str(err):
            return Outcome(case, "rejected", 2, str(err)[:200])
        return Outcome(case, "traceback", 1, f"ValueError: {str(err)[:200]}")
    except Exception as err:  # anything else escaping the controller is a bug
        return Outcome(case, "traceback", 1, f"{type(err).__name__}: {str(err)[:200]}")
    if expect == "misuse":
        return Outcome(case, "nonsense", 0, "misuse accepted")
    if not np.isfinite(out.desired_position).all():
        return Outcome(case, "nonsense", 0, f"reference {out.desired_position}")
    if expect == "reading" and out.dropped < 1:
        return Outcome(case, "nonsense", 0, "a bad reading was not dropped")
    if expect == "fault" and (
        out.fault is None or not np.array_equal(out.desired_position, before.desired_position)
    ):
        return Outcome(case, "nonsense", 0, f"fault {out.fault!r}, reference not held")
    if expect == "valid" and (out.fault is not None or out.dropped):
        return Outcome(case, "nonsense", 0, f"a valid input: fault {out.fault}, {out.dropped}")
    verdict = "rejected" if expect in ("reading", "fault") else "accepted"
    return Outcome(case, verdict, 0, f"dropped {out.dropped}, fault {out.fault}")


def _wire_messages(rng: random.Random):
    """(odometry, neighbours cloud, interferer cloud, alarm arrays, how many of them are
    malformed) as the duck-typed messages the node's callbacks read."""
    from types import SimpleNamespace as NS

    import numpy as np

    def stamp(ns=0):
        return NS(secs=ns // 10**9, nsecs=ns % 10**9)

    def odometry(p, v):
        vec = lambda a: NS(x=a[0], y=a[1], z=a[2])  # noqa: E731
        return NS(header=NS(stamp=stamp(), frame_id="world"), pose=NS(pose=NS(position=vec(p))),
                  twist=NS(twist=NS(linear=vec(v))))  # fmt: skip

    def cloud(names, rows, datatype=8, bigendian=False, cut=0):
        data = np.array(rows, dtype="<f8").reshape(len(rows), len(names))
        return NS(
            fields=[NS(name=nm, offset=8 * k, datatype=datatype, count=1)
                    for k, nm in enumerate(names)],
            width=len(rows), height=1, point_step=8 * len(names), is_bigendian=bigendian,
            data=data.tobytes()[: len(data.tobytes()) - cut], header=NS(stamp=stamp()),
        )  # fmt: skip

    def alarms(rows, label="alarms", width=7):
        dims = [NS(label=label, size=len(rows)), NS(label="c", size=width)]
        return NS(layout=NS(dim=dims), data=[x for r in rows for x in r])

    bad = 0
    p, v = [0.0, 0.0, 3.0], [0.0, 0.0, 0.0]
    if rng.random() < 0.15:
        p[rng.randrange(3)] = rng.choice(BAD_FLOATS)
        bad += 1
    names, rows = ["x", "y", "z", "id"], [[3.0, 0.0, 0.0, 1.0], [0.0, 3.0, 0.0, 2.0]]
    kw: dict[str, Any] = {}
    if rng.random() < 0.4:
        bad += 1
        kind = rng.choice(["nan", "huge id", "frac id", "neg id", "twice", "int8", "bigendian",
                           "cut", "missing", "far", "some velocities"])  # fmt: skip
        if kind == "nan":
            rows[0][rng.randrange(4)] = rng.choice(BAD_FLOATS)
        elif kind in ("huge id", "frac id", "neg id"):
            rows[1][3] = {"huge id": 1e300, "frac id": 1.5, "neg id": -1.0}[kind]
        elif kind == "twice":
            names, rows = [*names, "x"], [[*r, 9.0] for r in rows]
        elif kind == "int8":
            kw["datatype"] = 1
        elif kind == "bigendian":
            kw["bigendian"] = True
        elif kind == "cut":
            kw["cut"] = rng.randint(1, 15)
        elif kind == "missing":
            names, rows = names[:3], [r[:3] for r in rows]
        elif kind == "some velocities":  # vx, vy, vz come all three or none
            given = rng.choice([["vx"], ["vy", "vz"], ["vx", "vz"]])
            names, rows = [*names, *given], [[*r, *([1.0] * len(given))] for r in rows]
        else:
            rows[0][0] = 5e6
    nan3 = [NAN, NAN, NAN]
    alarm_rows = [[1.0, 1.0, 0.5, 1.0, *nan3]]
    label, width = "alarms", 7
    if rng.random() < 0.5:
        bad += 1
        kind = rng.choice(["label", "sender", "origin", "ts", "present", "info", "width"])
        if kind == "label":
            label = rng.choice(["alarms@xyz", "alarms@", "alarms@-5", "x", "alarms@1e3"])
        elif kind == "sender":
            alarm_rows[0][0] = rng.choice([1e300, -1.0, 1.5, NAN, 2.0**31])
        elif kind == "origin":
            alarm_rows[0][1] = rng.choice([1e300, -1.0, 1.5, INF])
        elif kind == "ts":
            alarm_rows[0][2] = rng.choice([NAN, INF, -1.0])
        elif kind == "present":
            alarm_rows[0][3] = rng.choice([2.0, 0.5, NAN])
        elif kind == "info":
            alarm_rows[0][4:] = [1.0, NAN, 2.0]
        else:
            width = 6
    return (odometry(p, v), cloud(names, rows, **kw), cloud(["x", "y", "z", "id"],
            [[6.0, 0.0, 0.0, 0.0]]), alarms(alarm_rows, label, width), bad)  # fmt: skip


def _wire_outcome(case: Case) -> Outcome:
    from types import SimpleNamespace as NS

    import numpy as np

    from shoal.ros.node import NodeConfig, OnboardNode

    rng = random.Random(case.seed)
    odo, nb, it, al, bad = _wire_messages(rng)
    n_agents = rng.choice([None, 3, 10])
    case.label = f"wire: {bad} malformed, n_agents {n_agents}"
    node = OnboardNode(0, NodeConfig(n_agents=n_agents), NS(rospy=NS(is_shutdown=lambda: False)))
    try:
        for callback, msg in ((node.on_odometry, odo), (node.on_neighbors, nb),
                              (node.on_interferers, it), (node.on_alarms, al)):  # fmt: skip
            callback(msg)
        out = node.step(0, 0.0)
        out2 = node.step(100_000_000, 0.1)
    except Exception as err:  # the node must never raise on what it receives
        return Outcome(case, "traceback", 1, f"{type(err).__name__}: {str(err)[:200]}")
    dropped = node.counters["dropped"]
    for o in (out, out2):
        if o is not None and not np.isfinite(o.desired_position).all():
            return Outcome(case, "nonsense", 0, "a non-finite reference")
    if dropped < bad:
        return Outcome(case, "nonsense", 0, f"{bad} malformed, {dropped} dropped")
    return Outcome(case, "rejected" if dropped else "accepted", 0, f"{dropped} dropped")


def run_in_process(case: Case) -> Outcome:
    """Run an ``onboard`` or ``wire`` case in this process and classify it."""
    sys.path.insert(0, str(SRC))
    return _onboard_outcome(case) if case.kind == "onboard" else _wire_outcome(case)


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
    for kind in ("file", "yaml", "set", "flag", "folder", "concurrent", "signal", "viewer",
                 "onboard", "wire"):  # fmt: skip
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
    parser.add_argument("--families", choices=["all", "cli", "inproc"], default="all",
                        help="every family, the command line's inputs only, or the onboard "
                        "API and the ROS wire only")  # fmt: skip
    args = parser.parse_args(argv)
    cases = generate(args.count, args.seed, args.families)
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
