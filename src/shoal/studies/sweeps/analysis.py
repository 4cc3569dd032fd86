"""The report of a sweep folder: each metric against each varied field, rates, distributions.

:func:`write_report` reads ``runs.parquet`` (:func:`shoal.studies.sweeps.store.read_runs`) and
writes, into ``SWEEP_DIR/report/``:

* ``<metric>-vs-<field>.png``: the metric's mean over the seeds at each value of the field,
  with its 95 % confidence interval (Student's t over the seeds), one line per combination of
  the other varied fields when they take few values (else pooled over them); a field with
  more than 20 distinct values (random draws) is cut into 10 quantile bins;
* ``rates-vs-<field>.png``: the share of runs with a capture (``captures > 0``), a collision
  (``collisions > 0``) and a split swarm (``max_groups > 1``), with 95 % Wilson intervals,
  each rate with its own marker and dash, set a little apart along x (equal rates do not
  hide each other);
* ``closest-approach.png``: the distribution (empirical CDF) of the closest swarm-interferer
  approach, per line;
* ``report.md`` and ``report.html`` (one self-contained file: the figures are embedded):
  the spec, run counts, the tables behind the figures (each column with its unit; the
  numbers of a table rounded alike, to :func:`decimals`).

Only finished runs count (``status: complete``); failed runs are counted and listed apart.
Everything is computed from the rows; nothing is stored twice.
"""

from __future__ import annotations

import base64
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from shoal.studies.sweeps.store import SPEC, read_runs, read_spec_file

__all__ = [
    "METRICS", "RATES", "binomial_interval", "decimals", "mean_interval", "partial_line",
    "write_report",
]  # fmt: skip

#: The metrics drawn against each field, when the rows have them (metric, unit).
METRICS = [
    ("min_interferer_distance", "m"),
    ("mean_interferer_distance", "m"),
    ("min_agent_distance", "m"),
    ("captures", ""),
    ("t_capture", "s"),
    ("collisions", ""),
    ("max_groups", ""),
    ("t_ed", "s"),
    ("t_ds", "s"),
]
#: The rates: (label, metric, threshold): the share of runs with metric > threshold.
RATES = [
    ("capture", "captures", 0),
    ("collision", "collisions", 0),
    ("fragmentation", "max_groups", 1),
]
_MAX_LEVELS = 20
_MAX_LINES = 6


def mean_interval(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and its two-sided ``level`` confidence interval (Student's t) of ``values``
    (NaN dropped); the interval is the mean itself for one value, NaNs for none."""
    from scipy.stats import t

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, math.nan
    m = float(v.mean())
    if v.size == 1:
        return m, m, m
    half = float(t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return m, m - half, m + half


def binomial_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Rate ``k / n`` and its Wilson score interval at ``level`` (NaNs for n = 0)."""
    if n == 0:
        return math.nan, math.nan, math.nan
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return k / n, float(ci.low), float(ci.high)


def _numeric(col: list[Any]) -> np.ndarray | None:
    if not col or any(isinstance(v, bool) or not isinstance(v, int | float) for v in col):
        return None
    return np.asarray(col, dtype=float)


def _levels(col: list[Any]) -> tuple[list[Any], list[Any]]:
    """Per-row level and the sorted distinct levels; numeric fields with many values are cut
    into quantile bins (level = the bin's centre)."""
    num = _numeric(col)
    distinct = sorted({json.dumps(v) for v in col})
    if num is not None and len(distinct) > _MAX_LEVELS:
        edges = np.unique(np.quantile(num, np.linspace(0, 1, 11)))
        idx = np.clip(np.searchsorted(edges, num, side="right") - 1, 0, len(edges) - 2)
        centres = (edges[:-1] + edges[1:]) / 2
        rows = [float(centres[i]) for i in idx]
        return rows, sorted(set(rows))
    if num is not None:
        return [float(v) for v in num], sorted({float(v) for v in num})
    return [json.dumps(v) if not isinstance(v, str) else v for v in col], sorted(
        {json.dumps(v) if not isinstance(v, str) else v for v in col}
    )


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_SHORT: dict[tuple[str, str], str] = {}  # (field, level) -> a short label, per report


def _shorten(field: str, levels: list[Any]) -> None:
    """Short labels for a field whose levels are mappings (JSON text): only the keys whose
    values differ between the levels, ``k=v``."""
    docs = []
    for level in levels:
        try:
            doc = json.loads(level) if isinstance(level, str) else None
        except ValueError:
            doc = None
        if not isinstance(doc, dict):
            return
        docs.append(doc)
    keys = sorted({k for d in docs for k in d})
    differ = [k for k in keys if len({json.dumps(d.get(k), sort_keys=True) for d in docs}) > 1]
    for level, doc in zip(levels, docs, strict=True):
        text = ", ".join(f"{k}={json.dumps(doc.get(k))}" for k in differ)
        _SHORT[(field, level)] = f"{field}: {text}" if text else field


def _label(key: Any) -> str:
    if not key:
        return "all runs"
    return ", ".join(_SHORT.get((k, v), f"{k}={v}") for k, v in key)


def decimals(values: list[float], significant: int = 3) -> int:
    """Decimals that give the largest finite ``abs(value)`` of ``values`` ``significant``
    digits (0 to 6): every number of one table is written with these."""
    v = np.abs(np.asarray([x for x in values if x is not None], dtype=float))
    v = v[np.isfinite(v) & (v > 0)]
    if not v.size:
        return 0
    return int(np.clip(significant - 1 - math.floor(math.log10(v.max())), 0, 6))


def _fmt(value: float, digits: int) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _level(x: Any) -> str:
    """A field's value in a table: a number in at most 6 significant digits."""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def _unit(unit: str) -> str:
    return f" [{unit}]" if unit else ""


#: The look of the k-th line of a figure: marker and dash (so that lines that coincide stay
#: told apart, in grey print too).
LINE_STYLES = [("o", "-"), ("s", "--"), ("^", ":"), ("D", "-."), ("v", (0, (5, 1))),
               ("P", (0, (1, 1)))]  # fmt: skip


def dodge(xs: list[float], lines: int, line: int) -> float:
    """How far line ``line`` of ``lines`` is set along x from the shared positions ``xs``:
    a fraction of their smallest gap, so coinciding points sit side by side."""
    gaps = np.diff(np.unique(np.asarray(xs, dtype=float)))
    step = float(gaps.min()) if gaps.size else 1.0
    return 0.0 if lines <= 1 else (line - (lines - 1) / 2) * 0.06 * step


def _errorbars(
    ax, pts: list[tuple[float, float, float, float]], label: str, line: int = 0, lines: int = 1
) -> None:
    """One line of means (x, mean, low, high) with its interval bars; ``line`` of ``lines``
    picks its marker and dash and its small shift along x (:func:`dodge`)."""
    p = np.array(pts, dtype=float)
    marker, dash = LINE_STYLES[line % len(LINE_STYLES)]
    ax.errorbar(
        p[:, 0] + dodge(list(p[:, 0]), lines, line), p[:, 1],
        yerr=[p[:, 1] - p[:, 2], p[:, 3] - p[:, 1]], marker=marker, ls=dash, capsize=3,
        label=label,
    )  # fmt: skip


def _finish(plt, fig, ax, xs, numeric_x, field, path: Path) -> None:
    """Axis ticks and label, grid, write the figure."""
    if not numeric_x:
        ax.set_xticks(range(len(xs)), [str(x) for x in xs], rotation=20)
    ax.set_xlabel(field)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(folder: str | Path) -> Path:
    """Write the figures and the report of a sweep folder; return ``report.md``'s path."""
    folder = Path(folder)
    from shoal.inputs import load_yaml_file
    from shoal.onboard.params import ParamsError

    doc = load_yaml_file(folder / SPEC, "sweep folder's spec") or {}  # bounded, regular
    spec = doc.get("spec", {}) if isinstance(doc, dict) else None
    if not isinstance(spec, dict):
        raise ParamsError(f"{folder / SPEC}: not a sweep folder's spec")
    varied = [v["path"] for v in spec.get("vary", [])]
    table = read_runs(folder)
    rows = table.to_pylist()
    ok = [r for r in rows if r.get("status") == "complete"]
    failed = [r for r in rows if r.get("status") == "failed"]
    out = folder / "report"
    out.mkdir(exist_ok=True)
    plt = _mpl()
    levels = {f: _levels([r.get(f) for r in ok]) for f in varied if ok}
    _SHORT.clear()
    for f, (_, distinct) in levels.items():
        if len(distinct) <= _MAX_LEVELS:
            _shorten(f, distinct)
    figures: list[tuple[str, Path]] = []
    tables: list[str] = []
    metrics = [(m, u) for m, u in METRICS if any(r.get(m) is not None for r in ok)]
    # a field drawn at random as a vector (e.g. an approach direction) has a level per run: it
    # is neither an axis nor a line; every other varied field is
    plotted = [
        f for f in varied
        if ok and 1 < len(levels[f][1]) and (_numeric(levels[f][0]) is not None
                                           or len(levels[f][1]) <= _MAX_LEVELS)
    ]  # fmt: skip
    for field in plotted:
        per_row, xs = levels[field]
        others = [g for g in plotted if g != field and len(levels[g][1]) <= _MAX_LINES]
        combos = math.prod(len(levels[g][1]) for g in others) if others else 1
        split = list(others) if combos <= _MAX_LINES else []
        groups: dict[tuple, list[int]] = {}
        for i, _ in enumerate(ok):
            key = tuple((g, levels[g][0][i]) for g in split)
            groups.setdefault(key, []).append(i)
        numeric_x = all(isinstance(x, float) for x in xs)
        pos = {x: (x if numeric_x else k) for k, x in enumerate(xs)}
        for metric, unit in metrics:
            fig, ax = plt.subplots(figsize=(6.4, 4.0))
            u = _unit(unit)
            lines = [
                f"| {field} | line | runs | mean{u} | 95 % interval{u} |",
                "|---|---|---|---|---|",
            ]
            cells = []
            ordered = sorted(groups.items(), key=lambda kv: str(kv[0]))
            for j, (key, idx) in enumerate(ordered):
                pts = []
                for x in xs:
                    vals = np.array(
                        [ok[i].get(metric) for i in idx if per_row[i] == x], dtype=object
                    )
                    vals = np.array([v for v in vals if v is not None], dtype=float)
                    m, lo, hi = mean_interval(vals)
                    pts.append((pos[x], m, lo, hi))
                    if vals.size:
                        cells.append((x, _label(key), vals.size, m, lo, hi))
                _errorbars(ax, pts, _label(key), j, len(ordered))
            d = decimals([c[3] for c in cells] + [c[5] for c in cells])
            lines += [
                f"| {_level(x)} | {lab} | {size} | {_fmt(m, d)} | [{_fmt(lo, d)}, {_fmt(hi, d)}] |"
                for x, lab, size, m, lo, hi in cells
            ]
            ax.set_ylabel(f"{metric} [{unit}]" if unit else metric)
            ax.set_title(f"{metric}: mean and 95 % interval over seeds", fontsize=10)
            if len(groups) > 1:
                ax.legend(fontsize=8)
            path = out / f"{metric}-vs-{field}.png"
            _finish(plt, fig, ax, xs, numeric_x, field, path)
            figures.append((f"{metric} against {field}", path))
            tables.append(f"### {metric} against {field}\n\n" + "\n".join(lines) + "\n")
        rates = [(lab, m, th) for lab, m, th in RATES if any(r.get(m) is not None for r in ok)]
        if rates:
            fig, ax = plt.subplots(figsize=(6.4, 4.0))
            lines = [
                f"| {field} | rate | runs | share [-] | 95 % Wilson interval [-] |",
                "|---|---|---|---|---|",
            ]
            for j, (lab, m, th) in enumerate(rates):
                pts = []
                for x in xs:
                    vals = [ok[i].get(m) for i in range(len(ok)) if per_row[i] == x]
                    vals = [v for v in vals if v is not None]
                    k = sum(v > th for v in vals)
                    share, lo, hi = binomial_interval(k, len(vals))
                    pts.append((pos[x], share, lo, hi))
                    lines.append(
                        f"| {_level(x)} | {lab} | {len(vals)} | {share:.3f} | "
                        f"[{lo:.3f}, {hi:.3f}] |"
                    )
                _errorbars(ax, pts, lab, j, len(rates))
            ax.set_ylim(-0.04, 1.04)
            ax.set_ylabel("share of runs")
            ax.set_title("rates with 95 % Wilson intervals (pooled over other fields)", fontsize=10)
            ax.legend(fontsize=8)
            path = out / f"rates-vs-{field}.png"
            _finish(plt, fig, ax, xs, numeric_x, field, path)
            figures.append((f"rates against {field}", path))
            tables.append(f"### Rates against {field}\n\n" + "\n".join(lines) + "\n")
    closest = [r.get("min_interferer_distance") for r in ok]
    if any(v is not None for v in closest):
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        # lines for the fields with the fewest values, as many as fit in _MAX_LINES lines
        split, count = [], 1
        for g in sorted((g for g in varied if ok and 1 < len(levels[g][1])),
                        key=lambda g: len(levels[g][1])):  # fmt: skip
            if count * len(levels[g][1]) <= _MAX_LINES:
                split.append(g)
                count *= len(levels[g][1])
        combos = list(itertools.product(*(levels[g][1] for g in split))) or [()]
        for combo in combos:
            vals = np.array(
                [
                    r.get("min_interferer_distance")
                    for i, r in enumerate(ok)
                    if all(levels[g][0][i] == c for g, c in zip(split, combo, strict=True))
                    and r.get("min_interferer_distance") is not None
                ],
                dtype=float,
            )
            if vals.size:
                v = np.sort(vals)
                ax.step(
                    v,
                    np.arange(1, v.size + 1) / v.size,
                    where="post",
                    label=_label(tuple(zip(split, combo, strict=True))),
                )
        ax.set_xlabel("closest swarm-interferer approach [m]")
        ax.set_ylabel("share of runs at or below")
        ax.set_title("distribution of the closest approach", fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = out / "closest-approach.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        figures.append(("distribution of the closest approach", path))
    md = [
        f"# Sweep {spec.get('name', folder.name)}",
        "",
        f"Base scenario `{spec.get('scenario')}`; fixed overrides: "
        f"{', '.join(f'`{s}`' for s in spec.get('set', [])) or 'none'}; varied: "
        f"{', '.join(f'`{v}`' for v in varied) or 'nothing'}; {spec.get('seeds', 1)} seed(s) per "
        "point.",
        "",
        f"{len(rows)} runs finished: {len(ok)} complete, {len(failed)} failed.",
        "",
    ]
    partial = partial_line(folder, len(rows))
    if partial is not None:  # what is missing says so, at the top
        md += [f"**{partial}**", ""]
    params = _base_params(spec)
    for line in _health(ok, params):  # a stuck alarm, a split (shoal.sim.metrics.safety)
        md += [f"**{line}**", ""]
    warning = _unsafe(ok, params)
    if warning is not None:  # collisions, pairs inside l, captures (shoal.sim.metrics.safety)
        md += [f"**{warning}**", ""]
    if failed:
        md += ["Failed runs (first 20):", ""]
        md += [f"- run {r['run']} (seed {r['seed']}): {r.get('error')}" for r in failed[:20]]
        md.append("")
    for title, path in figures:
        md += [f"![{title}]({path.relative_to(folder / 'report').as_posix()})", ""]
    md += tables
    report = out / "report.md"
    report.write_text("\n".join(md))
    _html(report, figures, "\n".join(md))
    return report


def _base_params(spec: dict) -> Any:
    """The swarm parameters of the sweep's base scenario (the defaults where it no longer
    loads)."""
    from shoal.onboard.params import ParamsError, SwarmParams
    from shoal.sim.scenario import load_scenario

    try:
        return load_scenario(spec["scenario"], list(spec.get("set", []))).params
    except (ParamsError, KeyError, OSError):  # a base scenario that no longer loads
        return SwarmParams()


def partial_line(folder: str | Path, done: int | None = None) -> str | None:
    """The line of a sweep folder whose sweep has not run every run (``status.json``: its
    state and runs in all; ``done``: the rows, default those of ``runs.parquet``), or None
    when it has, or ``status.json`` cannot say."""
    from shoal.inputs import load_json_file
    from shoal.onboard.params import ParamsError
    from shoal.studies.sweeps.store import STATUS

    folder = Path(folder)
    try:
        doc = load_json_file(folder / STATUS, "sweep's status")
    except (OSError, ParamsError):
        return None
    total, state = doc.get("runs_total"), doc.get("state")
    if type(total) is not int or not isinstance(state, str):
        return None
    done = read_runs(folder).num_rows if done is None else done
    if state == "complete" and done >= total:
        return None
    how = {"interrupted": "interrupted", "running": "running, or stopped without a word"}
    return (
        f"Partial: {done:,} of {total:,} runs (the sweep: {how.get(state, state[:40])}); the "
        "figures and tables show those, and the same shoal sweep command runs the rest."
    )


def _unsafe(ok: list[dict], params: Any) -> str | None:
    """The sweep's unsafe line (:func:`shoal.sim.metrics.safety.sweep_warning`) at the base
    scenario's safety distance l (``params``: :func:`_base_params`)."""
    from shoal.sim.metrics.safety import sweep_warning

    return sweep_warning(ok, params.safety_distance)


def _health(ok: list[dict], params: Any) -> list[str]:
    """The sweep's encounter, stuck-alarm and split lines
    (:func:`shoal.sim.metrics.safety.sweep_health`) at the base scenario's
    ``protocol.origin_expiry`` (``params``: :func:`_base_params`)."""
    from shoal.sim.metrics.safety import stuck_after, sweep_health

    return sweep_health(ok, stuck_after(params.protocol.origin_expiry))


def warning_lines(folder: str | Path) -> list[str]:
    """The lines that say a sweep folder's complete runs went wrong: the stuck-alarm and
    split lines, then the unsafe line; empty when none did."""
    folder = Path(folder)
    spec = read_spec_file(folder).get("spec", {})
    rows = [r for r in read_runs(folder).to_pylist() if r.get("status") == "complete"]
    params = _base_params(spec)
    unsafe = _unsafe(rows, params)
    return [*_health(rows, params), *([unsafe] if unsafe is not None else [])]


def _html(report: Path, figures: list[tuple[str, Path]], text: str) -> None:
    try:
        import markdown
    except ImportError:  # pragma: no cover - the plot extra brings it
        return
    for _, path in figures:  # embed: one self-contained file
        data = base64.b64encode(path.read_bytes()).decode()
        rel = path.relative_to(report.parent).as_posix()
        text = text.replace(f"]({rel})", f"](data:image/png;base64,{data})")
    body = markdown.markdown(text, extensions=["tables"])
    style = (
        "body{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse}td,th{border:1px solid #999;padding:.2em .5em}"
        "img{max-width:100%}"
    )
    report.with_suffix(".html").write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>shoal sweep</title>"
        f"<style>{style}</style></head><body>{body}</body></html>\n"
    )
