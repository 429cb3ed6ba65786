"""Sweeps and Monte Carlo studies: a TOML file names a base scenario and the axes over its
fields; `run_sweep` runs every combination on the Dask pool (studies/pool.py) and writes one
Parquet dataset, figures and a short report. docs/sweeps.md describes the file.

    base = "joint_actc-scaled_x1.5"      # a shipped scenario name or a path
    [set]                                 # fixed overrides for every run
    "master.duration" = 2.0
    [grid]                                # full factorial over these
    "controller.mass_factor" = [0.5, 1.0, 1.5, 2.0]
    "controller.kp" = { start = 50.0, stop = 100.0, num = 2 }
    [random]                              # Monte Carlo draws, crossed with the grid
    runs = 5
    seed = 1
    "plant.mass_factor" = { dist = "uniform", low = 0.8, high = 1.2 }
    "plant.link_mass_factor" = { dist = "normal", mean = 1.0, std = 0.1, per_link = true }

Every run is named by the content hash of its full scenario, so `--resume` computes only
the runs that have no row yet (or whose row is not complete), whatever order they come in.
"""

from __future__ import annotations

import contextlib
import difflib
import io
import itertools
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..results.outputs import (
    OutputError,
    atomic_file,
    atomic_write_text,
    listed_file_problem,
    now,
    verify,
    write_manifest,
)
from ..scenario import SCHEMA, Scenario, ScenarioError, check, load
from ..scenario.schema import _explicit
from .pool import (
    StopSignals,
    StudyInterrupted,
    Task,
    check_study_target,
    content_hash,
    execute,
    make_study_target,
    remove_stale_temporaries,
    run_to_folder,
    scenario_hash,
    stop_signals,
    worker_identity,
)

log = logging.getLogger(__name__)
SWEEP_DIR = Path(__file__).resolve().parent.parent / "sweeps"

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, a dependency there (pyproject)
    import tomli as tomllib

RESULTS = "results.parquet"
JOURNAL = "journal.jsonl"
TOP_KEYS = ("base", "name", "description", "metrics", "set", "grid", "random", "plot")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                 "lognormal": ("mean", "sigma")}
# Columns of every row besides the swept values and the run's metrics.
ID_COLUMNS = ("run", "index", "hash", "sample")
STATUS_COLUMNS = ("status", "error", "wall_time_s", "worker")
# Columns that differ between two identical sweeps: where and how fast a run ran.
MACHINE_COLUMNS = ("wall_time_s", "worker")
# The most runs a sweep may have unless raised (`max_runs`, `soacosim sweep --max-runs`): its
# size is counted from the axis sizes before any value, draw or run is made, so that a
# mistyped 1e9 is a one-line refusal instead of a MemoryError or hours of swapping.
MAX_RUNS = 100_000


class SweepError(ScenarioError):
    """A bad sweep file: the message names the file and the key."""


@dataclass
class Axis:
    """One `[grid]` axis: a scenario field by its dotted path and the values it takes."""

    path: str            # the scenario's dotted field path, e.g. "controller.kp"
    values: list[Any]


@dataclass
class RandomField:
    """One `[random]` draw: a field, its distribution (`uniform`, `normal`, `lognormal`),
    the distribution's parameters and whether each link or joint draws its own value."""

    path: str
    dist: str
    params: dict[str, float]
    per_link: bool


@dataclass
class Run:
    """One run of a sweep: its swept values, Monte Carlo draw, the checked scenario and
    its content hash (what `--resume` compares)."""

    index: int
    name: str
    values: dict[str, Any]     # swept value of each axis and random field, by path
    sample: int | None         # Monte Carlo draw, None without [random]
    data: dict[str, Any]       # the checked scenario
    hash: str
    path: Path | None = None   # its base scenario's file (relative [robot].urdf, fmu)


@dataclass
class Sweep:
    """A parsed sweep file: the base scenario(s), the fixed `[set]` overrides, the grid
    axes, the random fields with their sample count and seed, and the expanded runs."""

    path: Path | None
    name: str
    description: str
    base: Scenario
    fixed: dict[str, Any]
    axes: list[Axis]
    random: list[RandomField]
    samples: int
    seed: int | None
    metrics: list[str] | None
    plot: dict[str, Any]
    bases: list[Scenario] = field(default_factory=list)  # more than one: the axis "base"
    runs: list[Run] = field(default_factory=list)

    @property
    def swept(self) -> list[str]:
        return [a.path for a in self.axes] + [r.path for r in self.random]


def _where(path: Path | None) -> str:
    return f"sweep {path.name}" if path else "sweep"


def _split(path: str, where: str, table: str) -> tuple[str, str]:
    """A dotted scenario field path -> (section, field); unknown ones name the allowed."""
    if not isinstance(path, str) or path.count(".") != 1:
        raise SweepError(f"{where}: [{table}] {path!r}: a scenario field is named "
                         f"'section.field', e.g. 'controller.kp'")
    sec, key = path.split(".")
    sections = [s for s in SCHEMA if s]
    if sec not in sections:
        close = difflib.get_close_matches(sec, sections, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise SweepError(f"{where}: [{table}] {path!r}: unknown scenario section {sec!r}"
                         f"{hint}; sections: {', '.join(sections)}")
    if key not in SCHEMA[sec]:
        close = difflib.get_close_matches(key, list(SCHEMA[sec]), n=1)
        hint = f" (did you mean '{sec}.{close[0]}'?)" if close else ""
        raise SweepError(f"{where}: [{table}] {path!r}: unknown scenario field{hint}; "
                         f"fields of [{sec}]: {', '.join(SCHEMA[sec])}")
    return sec, key


def _number(value: Any, what: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SweepError(f"{where}: {what} must be a finite number, got {value!r}")
    return float(value)


def _axis_values(path: str, spec: Any, where: str, max_runs: int = MAX_RUNS) -> list[Any]:
    """A grid axis: a list of values, or a range {start, stop, num[, scale]} (inclusive);
    a range of more than `max_runs` values is refused before its values are made."""
    if isinstance(spec, list):
        if not spec:
            raise SweepError(f"{where}: [grid] {path!r}: the list of values is empty")
        return spec
    if isinstance(spec, dict):
        allowed = ("start", "stop", "num", "scale")
        for k in spec:
            if k not in allowed:
                raise SweepError(f"{where}: [grid] {path!r}: unknown key {k!r} of a range; "
                                 f"allowed: {', '.join(allowed)}")
        missing = [k for k in ("start", "stop", "num") if k not in spec]
        if missing:
            raise SweepError(f"{where}: [grid] {path!r}: a range needs start, stop and num "
                             f"(missing {', '.join(missing)})")
        start = _number(spec["start"], f"[grid] {path!r} start", where)
        stop = _number(spec["stop"], f"[grid] {path!r} stop", where)
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise SweepError(f"{where}: [grid] {path!r}: num must be an integer >= 1 "
                             f"(written without a decimal point or exponent), got {num!r}")
        if num > max_runs:
            raise SweepError(f"{where}: [grid] {path!r}: num = {num} is too many values of "
                             f"one axis: at least {_count(num)} runs, over --max-runs {max_runs}; "
                             f"lower num or raise --max-runs (max_runs= in Python)")
        scale = spec.get("scale", "linear")
        if scale == "linear":
            vals = np.linspace(start, stop, num)
        elif scale == "log":
            if start <= 0 or stop <= 0:
                raise SweepError(f"{where}: [grid] {path!r}: scale = 'log' needs start and "
                                 f"stop > 0")
            vals = np.geomspace(start, stop, num)
        else:
            raise SweepError(f"{where}: [grid] {path!r}: scale = {scale!r}; allowed: linear, "
                             f"log")
        return [float(v) for v in vals]
    raise SweepError(f"{where}: [grid] {path!r}: give a list of values or a range "
                     f"{{ start = ..., stop = ..., num = ... }}, got {spec!r}")


def _random_field(path: str, spec: Any, where: str) -> RandomField:
    if not isinstance(spec, dict) or "dist" not in spec:
        raise SweepError(f"{where}: [random] {path!r}: give a distribution, e.g. "
                         f"{{ dist = \"uniform\", low = 0.8, high = 1.2 }}")
    dist = str(spec["dist"]).replace("-", "").replace("_", "").lower()
    if dist not in DISTRIBUTIONS:
        raise SweepError(f"{where}: [random] {path!r}: dist = {spec['dist']!r}; allowed: "
                         f"uniform, normal, log-normal")
    names = DISTRIBUTIONS[dist]
    for k in spec:
        if k not in ("dist", "per_link", *names):
            raise SweepError(f"{where}: [random] {path!r}: unknown key {k!r} for dist = "
                             f"{spec['dist']!r}; allowed: dist, {', '.join(names)}, per_link")
    missing = [k for k in names if k not in spec]
    if missing:
        raise SweepError(f"{where}: [random] {path!r}: dist = {spec['dist']!r} needs "
                         f"{' and '.join(names)} (missing {', '.join(missing)})")
    params = {k: _number(spec[k], f"[random] {path!r} {k}", where) for k in names}
    if dist == "uniform" and not params["low"] < params["high"]:
        raise SweepError(f"{where}: [random] {path!r}: need low < high, got {params}")
    for k in ("std", "sigma"):
        if k in params and params[k] < 0:
            raise SweepError(f"{where}: [random] {path!r}: {k} must be >= 0, got {params[k]}")
    per_link = spec.get("per_link", False)
    if not isinstance(per_link, bool):
        raise SweepError(f"{where}: [random] {path!r}: per_link must be true or false")
    return RandomField(path, dist, params, per_link)


def _draw(rng: np.random.Generator, f: RandomField, n: int) -> Any:
    size = n if f.per_link else None
    p = f.params
    if f.dist == "uniform":
        v = rng.uniform(p["low"], p["high"], size)
    elif f.dist == "normal":
        v = rng.normal(p["mean"], p["std"], size)
    else:  # lognormal: mean and sigma of the underlying normal (numpy's convention)
        v = rng.lognormal(p["mean"], p["sigma"], size)
    return np.asarray(v, dtype=float).tolist() if f.per_link else float(v)


def _given(sc: Scenario) -> dict[str, Any]:
    """The fields a scenario sets explicitly: what a changed copy is checked from, so that
    the strictness check (scenario/schema.py, USED_BY) sees only fields someone set."""
    return sc.given if sc.given is not None else _explicit(sc.data)


def _apply(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    raw = json.loads(json.dumps(base))
    for path, value in changes.items():
        sec, key = path.split(".")
        raw.setdefault(sec, {})[key] = value
    return raw


def load_sweep(path: str | Path, *, max_runs: int = MAX_RUNS) -> Sweep:
    """Read and check a sweep file: its keys, every field path (against the scenario
    schema), its size (at most `max_runs` runs, see `sweep_size`) and every run's scenario
    (as `soacosim run` checks a scenario)."""
    p = Path(path)
    where = _where(p)
    if not p.is_file():
        raise SweepError(f"no sweep file {path}")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise SweepError(f"{where}: not a sweep file: not UTF-8 text (byte {exc.start}); "
                         f"a sweep is a TOML file (docs/sweeps.md)") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{where}: not valid TOML: {exc}") from None
    return parse_sweep(raw, p, max_runs=max_runs)


def _count(n: int) -> str:
    """1000000000 -> '1 000 000 000': a count a reader takes in at a glance."""
    return f"{n:,}".replace(",", " ")


def sweep_size(axes: list[int], samples: int) -> tuple[int, str]:
    """The number of runs of a grid with `axes` values per axis crossed with `samples`
    draws (integer arithmetic, nothing expanded), and how it comes about, e.g.
    "9 axes × 10 values = 1 000 000 000 runs"."""
    total = math.prod(axes) * samples
    if len(axes) > 1 and len(set(axes)) == 1:
        parts = [f"{len(axes)} axes × {_count(axes[0])} values"]
    else:
        parts = [f"{_count(n)} values" for n in axes]
    if samples > 1 or not parts:
        parts.append(f"{_count(samples)} random draws")
    return total, " × ".join(parts) + f" = {_count(total)} runs"


def _check_size(axes: list[Axis], samples: int, max_runs: int, where: str) -> None:
    total, how = sweep_size([len(a.values) for a in axes], samples)
    if total > max_runs:
        raise SweepError(f"{where}: {how}, over --max-runs {max_runs}; shrink [grid] or "
                         f"[random] runs, or raise --max-runs (max_runs= in Python)")


def parse_sweep(raw: dict[str, Any], path: Path | None = None, *,
                max_runs: int = MAX_RUNS) -> Sweep:
    """Check a sweep file's table `raw` (read from `path`, named in every error and the base
    of relative paths) and expand it into a `Sweep` with its runs; raises `SweepError` naming
    the key and the fix, and refuses more than `max_runs` runs before any run is made."""
    where = _where(path)
    if isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 1:
        raise SweepError(f"{where}: max_runs must be an integer >= 1, got {max_runs!r}")
    for k in raw:
        if k not in TOP_KEYS:
            close = difflib.get_close_matches(k, TOP_KEYS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SweepError(f"{where}: unknown key {k!r}{hint}; allowed: {', '.join(TOP_KEYS)}")
    refs = raw.get("base")
    if isinstance(refs, str):
        refs = [refs]
    if not isinstance(refs, list) or not refs or not all(isinstance(b, str) for b in refs):
        raise SweepError(f"{where}: 'base' (a shipped scenario name or a scenario file, or a "
                         f"list of them: an axis of its own) is required")
    bases = []
    for ref in refs:
        if path is not None and not Path(ref).is_absolute() and (path.parent / ref).exists():
            ref = str(path.parent / ref)
        try:
            bases.append(load(ref))
        except ScenarioError as exc:
            raise SweepError(f"{where}: base: {exc}") from None
    if len({b.name for b in bases}) != len(bases):
        raise SweepError(f"{where}: base: the scenarios' names repeat")
    base = bases[0]
    tables = {}
    for t in ("set", "grid", "random", "plot"):
        v = raw.get(t, {})
        if not isinstance(v, dict):
            raise SweepError(f"{where}: [{t}] must be a table")
        tables[t] = v
    fixed = {}
    for k, v in tables["set"].items():
        _split(k, where, "set")
        fixed[k] = v
    axes = [Axis("base", [b.name for b in bases])] if len(bases) > 1 else []
    for k, v in tables["grid"].items():
        _split(k, where, "grid")
        if k in fixed:
            raise SweepError(f"{where}: {k!r} is both in [set] and in [grid]")
        axes.append(Axis(k, _axis_values(k, v, where, max_runs)))
    rnd = dict(tables["random"])
    samples = rnd.pop("runs", 1 if not rnd else None)
    seed = rnd.pop("seed", None)
    fields = []
    for k, v in rnd.items():
        _split(k, where, "random")
        if k in fixed or any(a.path == k for a in axes):
            raise SweepError(f"{where}: {k!r} is in [random] and also in [set] or [grid]")
        fields.append(_random_field(k, v, where))
    if fields:
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise SweepError(f"{where}: [random] runs (the number of draws) must be an "
                             f"integer >= 1 (written without a decimal point or exponent), "
                             f"got {samples!r}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)
                                 or seed < 0):
            raise SweepError(f"{where}: [random] seed must be an integer >= 0, got {seed!r}")
    elif "runs" in tables["random"] or "seed" in tables["random"]:
        raise SweepError(f"{where}: [random] has runs/seed but no field to draw")
    _check_size(axes, samples or 1, max_runs, where)
    metrics = raw.get("metrics")
    if metrics is not None and (not isinstance(metrics, list) or not metrics or
                                not all(isinstance(m, str) for m in metrics)):
        raise SweepError(f"{where}: metrics must be a non-empty list of metric names")
    name = raw.get("name") or (path.stem if path else "sweep")
    sw = Sweep(path, str(name), str(raw.get("description", "")), base, fixed, axes, fields,
               samples or 1, seed, metrics, tables["plot"], bases=bases)
    _check_plot(sw, where)
    sw.runs = _expand(sw, where)
    if metrics is not None or sw.plot.get("metric") is not None:
        known = set(_metric_names(sw))
        for m in metrics or []:
            _known_metric(m, known, f"{where}: metrics")
        m = sw.plot.get("metric")
        if m is not None:
            # the figures draw a column of results.parquet: a kept metric
            _known_metric(m, set(metrics) if metrics else known, f"{where}: [plot] metric")
    return sw


def _known_metric(m: Any, known: set[str], what: str) -> None:
    if isinstance(m, str) and m in known:
        return
    close = difflib.get_close_matches(str(m), sorted(known), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise SweepError(f"{what}: unknown metric {m!r}{hint}; allowed: {', '.join(sorted(known))}")


def _check_plot(sw: Sweep, where: str) -> None:
    allowed = ("metric", "boundary")
    for k in sw.plot:
        if k not in allowed:
            raise SweepError(f"{where}: [plot] unknown key {k!r}; allowed: "
                             f"{', '.join(allowed)}")
    b = sw.plot.get("boundary")
    if b is not None and b != "sampled_loop":
        raise SweepError(f"{where}: [plot] boundary = {b!r}; allowed: 'sampled_loop' (the "
                         f"stability boundary of cosim.analysis.joint_loop over a "
                         f"controller.kp x controller.kv grid)")
    if b is not None and {a.path for a in sw.axes} != {"controller.kp", "controller.kv"}:
        raise SweepError(f"{where}: [plot] boundary needs a [grid] of exactly "
                         f"'controller.kp' and 'controller.kv'")


def _expand(sw: Sweep, where: str) -> list[Run]:
    """Every run: the grid's full factorial (first axis slowest) crossed with the draws."""
    fixed = {}
    for b in sw.bases or [sw.base]:
        try:
            fixed[b.name] = check(_apply(_given(b), sw.fixed), b.path)
        except ScenarioError as exc:
            raise SweepError(f"{where}: [set]: {exc}") from None
    dof = _dof(next(iter(fixed.values())))
    rng = np.random.default_rng(sw.seed)
    draws = [{f.path: _draw(rng, f, dof) for f in sw.random} for _ in range(sw.samples)]
    runs = []
    built: set[str] = set()
    combos = itertools.product(*[a.values for a in sw.axes])
    for combo in combos:
        for s, drawn in enumerate(draws):
            changes = {a.path: v for a, v in zip(sw.axes, combo, strict=True)}
            base_sc = fixed[changes.pop("base", sw.base.name)]
            changes.update(drawn)
            i = len(runs)
            try:
                sc = check(_apply(_given(base_sc), changes), base_sc.path)
                _built_once(sc, dict(zip([a.path for a in sw.axes], combo, strict=True)),
                            built)
            except ScenarioError as exc:
                show = ", ".join(f"{k} = {v!r}" for k, v in changes.items())
                raise SweepError(f"{where}: run {i} ({show}): {exc}") from None
            values = {k: _get(sc.data, k) for k in changes}
            if len(fixed) > 1:
                values = {"base": base_sc.name, **values}
            runs.append(Run(i, f"r{i:05d}", values, s if sw.random else None, sc.data,
                            scenario_hash(sc.data, base_sc.path), base_sc.path))
    return runs


def _built_once(sc: Scenario, changes: dict[str, Any], built: set[str]) -> None:
    """The checks `soacosim run` makes when it builds the diagram (a per-joint list of the
    robot's length, ...), once for each list value of the grid (a number always fits): a
    wrong one is refused before any run, not a failed row."""
    fresh = [f"{k}={json.dumps(v)}" for k, v in changes.items()
             if isinstance(v, list) and f"{k}={json.dumps(v)}" not in built]
    if not fresh:
        return
    from ..scenario import build_diagram

    diagram, _ = build_diagram(sc)
    diagram.blocks["plant"].close()
    built.update(fresh)


def _get(data: dict[str, Any], path: str) -> Any:
    sec, key = path.split(".")
    return data[sec][key]


def _dof(sc: Scenario) -> int:
    from ..scenario import robot_of

    return robot_of(sc).dof


def _metric_names(sw: Sweep) -> list[str]:
    """The fields of the run summary, from a two-step run of the base scenario."""
    from .runner import run_scenario

    step = sw.runs[0].data["master"]["step"]
    sc = check(_apply(_explicit(sw.runs[0].data), {"master.duration": 2 * step}),
               sw.base.path)
    _, rec = run_scenario(sc, progress=False)
    return list(rec)


# ------------------------------------------------------------------ one run (on a worker)


def sweep_task(data: dict[str, Any], base_path: str | None, keep: str | None,
               metrics: list[str] | None, engine: str | None = None) -> dict[str, Any]:
    """Run one scenario of a sweep; a failing run gives a `failed` row with its message."""
    from ..core.master import SimulationError
    from .runner import run_scenario

    t0 = time.perf_counter()
    ident = worker_identity()
    row: dict[str, Any] = {}
    # The FMU's log lines (printed by fmpy) of hundreds of runs would bury the progress
    # bar: they are kept, and the last ones end the error message of a failed run.
    chatter = io.StringIO()
    try:
        sc = Scenario(data, Path(base_path) if base_path else None)
        with contextlib.redirect_stdout(chatter):
            if keep is None:
                _, rec = run_scenario(sc, progress=False, engine=engine)
            else:
                rec = run_to_folder(sc, Path(keep), plot=False, engine=engine)
        rec = {k: v for k, v in rec.items() if k != "wall_time_s"}
        if metrics is not None:
            rec = {k: rec.get(k) for k in metrics}
        row.update(rec)
        row.update(status="complete", error=None)
    except SimulationError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    log = [ln for ln in chatter.getvalue().splitlines() if ln.strip()]
    if row["status"] == "failed" and log:
        row["error"] += " | FMU: " + " / ".join(log[-2:])
    row["wall_time_s"] = time.perf_counter() - t0
    row["worker"] = ident.get("worker")
    return {"status": row["status"], "row": row, **ident}


# ------------------------------------------------------------------ the sweep


def _row_order(sw: Sweep, metric_cols: list[str]) -> list[str]:
    return [*ID_COLUMNS, *sw.swept, *metric_cols, *STATUS_COLUMNS]


def _table(sw: Sweep, rows: list[dict[str, Any]]) -> Any:
    """The Parquet table: one row per run in run order; columns ids, swept values (by
    field path), metrics, status columns."""
    import pyarrow as pa

    rows = sorted(rows, key=lambda r: r["index"])
    metric_cols: list[str] = []
    skip = set(ID_COLUMNS) | set(sw.swept) | set(STATUS_COLUMNS)
    for r in rows:
        for k in r:
            if k not in skip and k not in metric_cols:
                metric_cols.append(k)
    cols = _row_order(sw, metric_cols)
    arrays = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds: keep them as JSON text
            arrays[c] = pa.array([None if v is None else json.dumps(v) for v in vals])
    return pa.table(arrays)


def write_results(out: Path, sw: Sweep, rows: list[dict[str, Any]]) -> Path:
    """Write `out/results.parquet` atomically, one row per run (swept values, metrics,
    status, error, wall time, worker); returns its path."""
    import pyarrow.parquet as pq

    table = _table(sw, rows)
    with atomic_file(out / RESULTS, "wb") as fh:
        pq.write_table(table, fh)
    return out / RESULTS


def read_results(out: Path) -> list[dict[str, Any]]:
    """Rows of an earlier results.parquet (none when it is missing or unreadable)."""
    import pyarrow.parquet as pq

    try:
        return pq.read_table(out / RESULTS).to_pylist()
    except (OSError, ValueError):
        return []


def _journal_line(row: dict[str, Any]) -> str:
    """One journal line: the row and its checksum, so that a resume trusts only lines
    written whole by a sweep."""
    return json.dumps({"row": row, "sha256": content_hash(row)}) + "\n"


def _read_journal(out: Path) -> list[dict[str, Any]]:
    rows = []
    try:
        text = (out / JOURNAL).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return rows
    for line in text.splitlines():
        # A line cut short by a kill, or changed since, is dropped: that run is computed
        # again.
        try:
            rec = json.loads(line)
            if isinstance(rec, dict) and isinstance(rec.get("row"), dict) and \
                    rec.get("sha256") == content_hash(rec["row"]):
                rows.append(rec["row"])
        except ValueError:
            continue
    return rows


def run_sweep(sweep: Sweep | str | Path, out: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, overwrite: bool = False, resume: bool = False,
              keep_logs: bool = False, plot: bool = True, progress: bool = False,
              dashboard_address: str = ":8787", echo: Any = log.info,
              engine: str | None = None, max_runs: int = MAX_RUNS) -> dict[str, Any]:
    """Run a sweep into `out`: results.parquet, manifest.json, sweep.toml, report.md and
    figures (and runs/<name>/ per run with `keep_logs`). A non-empty `out` is refused unless
    `overwrite` (replaced whole) or `resume` (only runs without a complete row, or whose
    scenario changed, are computed). `engine` ("auto", "native", "python"; None: the
    scenario's `[master] engine`) is every run's master engine (not part of a run's hash).
    A sweep of more than `max_runs` runs is refused (SweepError) before `out` is touched.
    `echo` takes each progress line (default: this module's logger at INFO).
    Nothing in `out` changes until the cluster is up: one that cannot be started or
    reached (PoolError) leaves the folder as it was.
    SIGINT/SIGTERM: the finished rows are written, then StudyInterrupted is raised."""
    sw = sweep if isinstance(sweep, Sweep) else load_sweep(sweep, max_runs=max_runs)
    _check_size(sw.axes, sw.samples, max_runs, _where(sw.path))
    with stop_signals() as stop:
        outcome = _run_sweep(sw, Path(out), stop, workers=workers, scheduler=scheduler,
                             overwrite=overwrite, resume=resume, keep_logs=keep_logs,
                             plot=plot, progress=progress,
                             dashboard_address=dashboard_address, echo=echo, engine=engine)
    if stop.signum is not None:
        raise StudyInterrupted(stop.signum, outcome)
    return outcome


def _run_sweep(sw: Sweep, out: Path, stop: StopSignals, *, workers: int | None,
               scheduler: str | None, overwrite: bool, resume: bool, keep_logs: bool,
               plot: bool, progress: bool, dashboard_address: str, echo: Any,
               engine: str | None) -> dict[str, Any]:
    """run_sweep's stages, with SIGINT/SIGTERM recorded in `stop`: nothing in `out` is
    changed until the cluster is up (or a signal came first)."""
    old = check_study_target(out, overwrite=overwrite, resume=resume)
    if old is not None and old.get("kind") not in (None, "sweep"):
        raise OutputError(f"--out {out}: holds a {old.get('kind')}, not a sweep")
    started = now()
    t0 = time.perf_counter()
    if old is not None and old.get("damaged"):
        echo(f"resume: {old['damaged']}: rows are reused only from files that verify")
    rows, reused = _reusable_rows(sw, out, old, keep_logs, echo)
    if old is not None:
        echo(f"resume: {len(reused)} of {len(sw.runs)} runs complete, "
             f"{len(sw.runs) - len(reused)} to compute")
    status = {run.name: ("complete" if run.name in rows else "interrupted")
              for run in sw.runs}
    runs_dir = out / "runs"
    todo = [run for run in sw.runs if run.name not in rows]
    tasks = [Task(run.name, (f"soacosim-sweep-{sw.name}", run.index), _task_entry,
                  (run.data, str(run.path.resolve()) if run.path else None,
                   str((runs_dir / run.name).resolve()) if keep_logs else None, sw.metrics,
                   engine, run.index))
             for run in todo]
    with contextlib.ExitStack() as files:
        journal: list[Any] = []

        def on_ready() -> None:
            make_study_target(out, overwrite=overwrite)
            if sw.path is not None:
                atomic_write_text(out / "sweep.toml", sw.path.read_text())
            # The journal holds the rows finished in this session until results.parquet
            # does, and is removed only once the manifest vouches for that file.
            if reused:
                write_results(out, sw, list(rows.values()))
            else:
                (out / RESULTS).unlink(missing_ok=True)
            _write_sweep_manifest(out, sw, status, started, "running")
            (out / JOURNAL).unlink(missing_ok=True)
            if keep_logs:
                runs_dir.mkdir(exist_ok=True)
            journal.append(files.enter_context(open(out / JOURNAL, "a")))

        ex = execute(tasks, workers=workers, scheduler=scheduler,
                     dashboard_address=dashboard_address, echo=echo, progress=progress,
                     label=f"sweep {sw.name}", on_ready=on_ready, stop=stop,
                     on_result=_journal_rows(sw, journal, rows, status))
        if not journal:  # stopped before the cluster was up
            on_ready()
    if keep_logs:
        remove_stale_temporaries(runs_dir)
    write_results(out, sw, list(rows.values()))
    _write_sweep_manifest(out, sw, status, started, "running")
    (out / JOURNAL).unlink(missing_ok=True)
    interrupted = stop.signum is not None
    figures: list[str] = []
    if plot and not interrupted:
        figures = [p.name for p in sweep_figures(sw, list(rows.values()), out)]
    counts = {s: sum(1 for v in status.values() if v == s)
              for s in ("complete", "failed", "interrupted")}
    atomic_write_text(out / "report.md", sweep_report(sw, list(rows.values()), figures,
                                                      counts, interrupted))
    _write_sweep_manifest(out, sw, status, started,
                          "interrupted" if stop.signum is not None else "complete",
                          counts=counts)
    return {"runs": len(sw.runs), "computed": len(ex.results) + len(ex.errors),
            "reused": len(reused), "counts": counts, "dashboard": ex.dashboard,
            "worker_deaths": ex.deaths, "wall_time_s": time.perf_counter() - t0,
            "results": str(out / RESULTS), "figures": figures}


def _reusable_rows(sw: Sweep, out: Path, old: dict[str, Any] | None, keep_logs: bool,
                   echo: Any = log.info) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """The rows an earlier sweep in `out` left complete for runs of the same hash, from
    verified files only: results.parquet when it agrees with the sweep's manifest (size and
    SHA-256), and the journal lines of a session that was stopped whose own checksums
    agree; with `keep_logs` also the kept run folder verified. By run name, and the names."""
    by_hash = {}
    if old is not None:
        for r in _verified_results(out, old, echo) + _read_journal(out):
            if r.get("status") == "complete":
                by_hash[r["hash"]] = r
    rows: dict[str, dict[str, Any]] = {}
    reused = []
    for run in sw.runs:
        r = by_hash.get(run.hash)
        if r is not None and keep_logs and not verify(out / "runs" / run.name):
            r = None
        if r is not None:
            rows[run.name] = {**r, "run": run.name, "index": run.index, "sample": run.sample,
                              **run.values}
            reused.append(run.name)
    return rows, reused


def _verified_results(out: Path, old: dict[str, Any], echo: Any) -> list[dict[str, Any]]:
    """The rows of results.parquet when the sweep's manifest vouches for the file; else
    none, and one line saying why (those runs are computed again)."""
    if not (out / RESULTS).exists():
        return []
    why = (f"{old['damaged']}, so {out / RESULTS} cannot be verified" if old.get("damaged")
           else listed_file_problem(out, old, RESULTS))
    if why is not None:
        echo(f"resume: {why}; its rows are not reused (those runs are computed again)")
        return []
    return read_results(out)


def _write_sweep_manifest(out: Path, sw: Sweep, status: dict[str, str], started: str,
                          state: str, **extra: Any) -> None:
    hashes = {run.name: run.hash for run in sw.runs}
    write_manifest(out, status=state, started=started, kind="sweep",
                   runs=[{"name": n, "status": s, "hash": hashes[n]} for n, s in status.items()],
                   **extra)


def _journal_rows(sw: Sweep, journal: list[Any], rows: dict[str, dict[str, Any]],
                  status: dict[str, str]) -> Any:
    """execute's `on_result`: each finished run's row into `rows` and, synced, one line of
    the journal, so that a kill loses no finished run."""

    def on_result(task: Task, res: dict[str, Any] | None, err: str | None) -> None:
        run = sw.runs[task.args[-1]]
        row = dict(res["row"]) if res is not None else {
            "status": "failed", "error": err, "wall_time_s": None, "worker": None}
        row.update(run=run.name, index=run.index, hash=run.hash, sample=run.sample,
                   **run.values)
        rows[run.name] = row
        status[run.name] = row["status"]
        journal[0].write(_journal_line(row))
        journal[0].flush()
        os.fsync(journal[0].fileno())

    return on_result


def _task_entry(data: dict[str, Any], base_path: str | None, keep: str | None,
                metrics: list[str] | None, engine: str | None, index: int) -> dict[str, Any]:
    """The Dask task of one run (its index travels along so the client can place it)."""
    return sweep_task(data, base_path, keep, metrics, engine)


# ------------------------------------------------------------------ figures and report


def _plot_metric(sw: Sweep, rows: list[dict[str, Any]]) -> str:
    m = sw.plot.get("metric")
    if m:
        return str(m)
    keep = sw.metrics or []
    return "rms_error_rad" if not keep or "rms_error_rad" in keep else keep[0]


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _group_key(row: dict[str, Any], cats: list[str]) -> str:
    return ", ".join(f"{c.split('.')[-1]}={row.get(c)}" for c in cats) or "all"


def sweep_figures(sw: Sweep, rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """1-D: metric vs value (median and the spread across draws); 2-D: a heat map of the
    median; Monte Carlo: a box plot per controller. Failed runs are left out (counted in
    the report)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = _plot_metric(sw, rows)
    ok = [r for r in rows if r.get("status") == "complete"
          and isinstance(r.get(metric), int | float) and np.isfinite(r[metric])]
    if not ok:
        return []
    num_axes = [a for a in sw.axes if len(a.values) > 1 and _numeric(a.values)]
    cats = [a.path for a in sw.axes if len(a.values) > 1 and not _numeric(a.values)]
    paths: list[Path] = []
    if len(num_axes) == 1:
        ax_path = num_axes[0].path
        fig, ax = plt.subplots(figsize=(7, 4.2))
        groups: dict[str, list[dict[str, Any]]] = {}
        for r in ok:
            groups.setdefault(_group_key(r, cats), []).append(r)
        for label, rs in groups.items():
            xs = sorted({r[ax_path] for r in rs})
            by_x = [[r[metric] for r in rs if r[ax_path] == x] for x in xs]
            med = [float(np.median(v)) for v in by_x]
            line, = ax.plot(xs, med, "o-", ms=3, label=f"{label} (median)")
            if any(len(v) > 1 for v in by_x):
                lo = [float(np.percentile(v, 10)) for v in by_x]
                hi = [float(np.percentile(v, 90)) for v in by_x]
                ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2,
                                label=f"{label} (10-90 % over draws)")
        ax.set_xlabel(ax_path)
        ax.set_ylabel(metric)
        if all(r[metric] > 0 for r in ok):
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title(f"{sw.name}: {metric} over {ax_path}")
        paths.append(_save(fig, out / "sweep_1d.png"))
    elif len(num_axes) == 2:
        paths.append(_heatmap(sw, rows, metric, num_axes, out))
    if sw.random:
        groups = {}
        for r in ok:
            groups.setdefault(str(r.get("controller", "all")), []).append(r[metric])
        fig, ax = plt.subplots(figsize=(6, 4))
        labels = list(groups)
        ax.boxplot([groups[k] for k in labels], showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels)
        ax.set_ylabel(metric)
        ax.set_xlabel("controller")
        ax.set_title(f"{sw.name}: {metric} over {sw.samples} draws x "
                     f"{max(1, len(ok) // max(1, sw.samples))} grid points")
        ax.grid(True, alpha=0.3)
        paths.append(_save(fig, out / "sweep_distribution.png"))
    return paths


def _heatmap(sw: Sweep, rows: list[dict[str, Any]], metric: str, axes: list[Axis],
             out: Path) -> Path:
    import matplotlib.pyplot as plt

    ax_x, ax_y = axes[1], axes[0]
    xs, ys = sorted(set(ax_x.values)), sorted(set(ax_y.values))
    grid = np.full((len(ys), len(xs)), np.nan)
    failed = np.zeros_like(grid, dtype=bool)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            cell = [r for r in rows if r.get(ax_x.path) == x and r.get(ax_y.path) == y]
            vals = [r[metric] for r in cell if r.get("status") == "complete"
                    and isinstance(r.get(metric), int | float) and np.isfinite(r[metric])]
            if vals:
                grid[i, j] = float(np.median(vals))
            failed[i, j] = bool(cell) and not vals
    fig, ax = plt.subplots(figsize=(7, 5.2))
    from matplotlib.colors import LogNorm

    pos = grid[np.isfinite(grid) & (grid > 0)]
    norm = LogNorm(vmin=pos.min(), vmax=pos.max()) if pos.size and np.all(
        grid[np.isfinite(grid)] > 0) else None
    mesh = ax.pcolormesh(_edges(xs), _edges(ys), np.ma.masked_invalid(grid), norm=norm,
                         cmap="viridis", shading="flat")
    fig.colorbar(mesh, ax=ax, label=f"median {metric}")
    fy, fx = np.nonzero(failed)
    if fx.size:
        ax.plot(np.asarray(xs)[fx], np.asarray(ys)[fy], "rx", ms=6, label="failed / diverged")
    if sw.plot.get("boundary") == "sampled_loop":
        _boundary(sw, ax, ax_x.path, ax_y.path, xs, ys)
    if ax_x.values and min(xs) > 0 and max(xs) / min(xs) > 20:
        ax.set_xscale("log")
    if ax_y.values and min(ys) > 0 and max(ys) / min(ys) > 20:
        ax.set_yscale("log")
    ax.set_xlabel(ax_x.path)
    ax.set_ylabel(ax_y.path)
    ax.set_title(f"{sw.name}: median {metric}")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left")
    return _save(fig, out / "sweep_heatmap.png")


def _edges(v: list[float]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.size == 1:
        return np.array([a[0] * 0.9, a[0] * 1.1]) if a[0] else np.array([-0.5, 0.5])
    if np.all(a > 0) and a[-1] / a[0] > 20:  # log-spaced axes: geometric cell edges
        la = np.log(a)
        mid = (la[1:] + la[:-1]) / 2
        return np.exp(np.concatenate([[2 * la[0] - mid[0]], mid, [2 * la[-1] - mid[-1]]]))
    mid = (a[1:] + a[:-1]) / 2
    return np.concatenate([[2 * a[0] - mid[0]], mid, [2 * a[-1] - mid[-1]]])


def predicted_stable(sw: Sweep, kp: float, kv: float) -> bool:
    """The sampled-loop prediction (cosim.analysis.joint_loop): one joint of CTC with the
    controller's mass factor, zero-order hold at the master step and a one-sample delay."""
    from ..analysis.loop import joint_loop

    d = sw.runs[0].data
    # alpha: the controller's masses over the plant's (joint_loop's model error)
    alpha = d["controller"]["mass_factor"] / d["plant"]["mass_factor"]
    return bool(joint_loop(kp, kv, alpha=alpha, ts=d["master"]["step"], delay=1).stable)


def _boundary(sw: Sweep, ax: Any, px: str, py: str, xs: list[float], ys: list[float]) -> None:
    fx = np.geomspace(min(xs), max(xs), 60) if min(xs) > 0 else np.linspace(min(xs), max(xs), 60)
    fy = np.geomspace(min(ys), max(ys), 60) if min(ys) > 0 else np.linspace(min(ys), max(ys), 60)
    stable = np.zeros((fy.size, fx.size))
    for i, y in enumerate(fy):
        for j, x in enumerate(fx):
            kp, kv = (x, y) if px == "controller.kp" else (y, x)
            stable[i, j] = predicted_stable(sw, kp, kv)
    if 0 < stable.mean() < 1:
        ax.contour(fx, fy, stable, levels=[0.5], colors="w", linewidths=2)
        ax.plot([], [], "w-", lw=2, label="predicted stability boundary (sampled loop, "
                                          "1-sample delay)")


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_file(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
    return path


def sweep_report(sw: Sweep, rows: list[dict[str, Any]], figures: list[str],
                 counts: dict[str, int], interrupted: bool) -> str:
    """The sweep's `report.md`: what was swept, how many runs completed or failed, the
    median, min and max of the plotted metric, the failed runs with their errors and the
    `figures`."""
    metric = _plot_metric(sw, rows)
    lines = [f"# Sweep {sw.name}", ""]
    if sw.description:
        lines += [sw.description, ""]
    lines += [f"Base scenario `{sw.base.name}`; {len(sw.runs)} runs: "
              + (" x ".join(f"`{a.path}` ({len(a.values)})" for a in sw.axes) or "no grid")
              + (f", crossed with {sw.samples} Monte Carlo draws (seed {sw.seed}) of "
                 + ", ".join(f"`{f.path}` ({f.dist}"
                             + (", per link" if f.per_link else "") + ")" for f in sw.random)
                 if sw.random else "") + ".", "",
              f"Runs complete: {counts['complete']}, failed: {counts['failed']}"
              + (f", not computed (interrupted): {counts['interrupted']}" if
                 counts["interrupted"] else "") + ". Data: `results.parquet` (one row per "
              "run; load with pandas, polars or duckdb).", ""]
    if interrupted:
        lines += ["**The sweep was interrupted**; `soacosim sweep FILE --out DIR --resume` "
                  "computes the missing runs.", ""]
    ok = [r for r in rows if r.get("status") == "complete"
          and isinstance(r.get(metric), int | float)]
    if ok:
        vals = np.array([r[metric] for r in ok], dtype=float)
        fin = vals[np.isfinite(vals)]
        if fin.size:
            lines += [f"`{metric}` over the complete runs: median {np.median(fin):.3e}, "
                      f"min {fin.min():.3e}, max {fin.max():.3e}.", ""]
    failed = [r for r in rows if r.get("status") == "failed"]
    if failed:
        lines += ["## Failed runs", ""]
        for r in sorted(failed, key=lambda r: r["index"])[:20]:
            vals = ", ".join(f"{k} = {_fmt(r.get(k))}" for k in sw.swept)
            lines.append(f"- {r['run']} ({vals}): {r.get('error')}")
        if len(failed) > 20:
            lines.append(f"- ... and {len(failed) - 20} more (column `error`)")
        lines.append("")
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def shipped_sweeps() -> list[Path]:
    """The example sweep files that come with the package (cosim/sweeps/)."""
    return sorted(SWEEP_DIR.glob("*.toml"))


def resolve(path: str) -> Path:
    """A sweep file, or the name of a shipped one."""
    p = Path(path)
    if not p.exists():
        cand = SWEEP_DIR / f"{p.name}.toml"
        if cand.exists():
            return cand
    return p

