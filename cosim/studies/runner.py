"""One run of a scenario, as a pipeline whose every stage happens once, in its own room:

    load, check    cosim.scenario (`load`, `check`): the caller's; a checked `Scenario`
                   comes in, and an engine override replaces that one field
                   (`Scenario.with_engine`) instead of checking the whole scenario again
    build          cosim.scenario.build_diagram: the diagram and its context, which carries
                   what the later stages need (robots, trajectory, logged signals, the
                   estimates' bounds, the stability guard's gain margin computed once,
                   torque limits, the scenario's name, study and controller settings)
    run            cosim.core.master.Master: with an output folder the log is streamed to
                   `result.parquet` while the run goes
    measure        cosim.report.metrics: the summary record, from the log and the context
    write, report  result files, metadata.json, summary.json, the figures
                   (cosim.report.figures) and manifest.json

With an output folder the run owns it (cosim/results/outputs.py RunFolder): everything is
written into a fresh temporary folder beside the target, the log streamed (memory bounded by
one chunk), and the folder renamed into place whatever the outcome, with manifest.json
saying `complete`, `failed` or `interrupted`. The fields of summary.json are described in
docs/results.md.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..core.master import Master, SimulationError, SimulationInterrupted
from ..report.metrics import metrics
from ..results.outputs import (
    OutputError,
    OutputExistsError,
    RunFolder,
    atomic_write_text,
    check_free_space,
)
from ..results.result import BYTES_PER_VALUE, ParquetLog, Result, parse_formats, versions
from ..scenario import Scenario, build_diagram

# Figures of a long run show every k-th sample, at most this many (metrics use them all).
FIGURE_SAMPLES = 50_000


def run_scenario(sc: Scenario, out: str | Path | None = None, *, overwrite: bool = False,
                 plot: bool = False, progress: bool | None = None,
                 formats: str | Iterable[str] | None = None,
                 engine: str | None = None,
                 manifest_fields: dict[str, Any] | None = None
                 ) -> tuple[Result, dict[str, Any]]:
    """Simulate a scenario. With `out`, write the log (result.parquet, plus result.csv /
    result.mat when `formats` or the scenario's `[master] formats` name them),
    metadata.json, summary.json and (with `plot`) the figures into the folder `out`,
    which must not exist or be empty unless `overwrite` (then the old folder is replaced
    whole, whatever the outcome).

    A failed run keeps its partial log (manifest status `failed`) and raises
    SimulationError; SIGINT/SIGTERM keep it too (status `interrupted`) and raise
    SimulationInterrupted. The folder is refused before simulating when it cannot be
    written or its file system has no room for the log. `engine` (cosim.Master's:
    "auto", "native" or "python") overrides the scenario's `[master] engine`; the engine
    that ran is `engine` in metadata.json. `manifest_fields` are added to the folder's
    manifest.json (a study's run: the content hash its resume compares)."""
    if engine is not None:
        sc = sc.with_engine(engine)
    fmts = _formats(sc, formats)
    if out is None:
        return _run_in_memory(sc, progress)
    try:
        # refuses a non-empty folder, a file
        folder = RunFolder(out, overwrite=overwrite, fields=manifest_fields)
    except OutputExistsError:
        raise OutputExistsError(f"--out {out}: exists and is not empty; pass --overwrite to "
                                f"replace it whole") from None
    diagram, ctx = build_diagram(sc)
    try:
        master = _master(sc, diagram, ctx, progress)
        _check_room(sc, master, folder.target, fmts)
        with folder:  # creates the temporary folder: refused here when not writable
            try:
                return _run_into(sc, folder, master, ctx, fmts, plot)
            except OutputError as exc:  # name the file where it will be, not the tmp one
                raise OutputError(str(exc.strerror or exc).replace(
                    str(folder.tmp), str(folder.target))) from exc
    finally:
        diagram.blocks["plant"].close()


def _formats(sc: Scenario, formats: str | Iterable[str] | None) -> tuple[str, ...]:
    """The result files to write: `formats` or the scenario's (checked by `check`), with
    result.parquet first. It is the streamed log itself, always kept: CSV and .mat are
    exports of it, and the returned Result reads its signals from it when asked for."""
    asked = parse_formats(formats) if formats is not None else tuple(sc["master"]["formats"])
    return ("parquet", *(f for f in asked if f != "parquet"))


def _master(sc: Scenario, diagram: Any, ctx: dict[str, Any], progress: bool | None) -> Master:
    m = sc["master"]
    return Master(diagram, m["step"], log_every=m["log_every"], log=ctx["log"],
                  progress=progress, engine=m["engine"], algorithm=m["algorithm"])


def _check_room(sc: Scenario, master: Master, target: Path, fmts: tuple[str, ...]) -> None:
    """Refuse the run before it starts when the target's file system cannot hold its log."""
    duration = sc["master"]["duration"]
    values = master.log_rows(duration) * len(master.log_columns())
    need = int(values * sum(BYTES_PER_VALUE[f] for f in fmts)) + 1_000_000
    check_free_space(target.parent, need,
                     f"the log ({master.log_rows(duration)} samples x "
                     f"{len(master.log_columns())} columns as {', '.join(fmts)})")


def _measure(sc: Scenario, res: Result, ctx: dict[str, Any], wall: float) -> dict[str, Any]:
    """The measure stage: the summary record of a finished run."""
    rec = metrics(sc, res, ctx)
    rec["wall_time_s"] = wall
    return rec


def _run_in_memory(sc: Scenario, progress: bool | None) -> tuple[Result, dict[str, Any]]:
    diagram, ctx = build_diagram(sc)
    t0 = time.perf_counter()
    meta = _metadata(sc, diagram, ctx)
    try:
        master = _master(sc, diagram, ctx, progress)
        try:
            res = master.run(sc["master"]["duration"])
        except (SimulationError, SimulationInterrupted) as exc:
            meta["engine"] = exc.result.engine
            exc.result.metadata = meta
            raise
    finally:
        diagram.blocks["plant"].close()
    meta["wall_time_s"] = time.perf_counter() - t0
    meta["engine"] = res.engine
    res.metadata = meta
    return res, _measure(sc, res, ctx, meta["wall_time_s"])


def _metadata(sc: Scenario, diagram: Any, ctx: dict[str, Any]) -> dict[str, Any]:
    from ..report.animate import URDF_RECORD, urdf_record

    meta = {"scenario": sc.data, "scenario_file": str(sc.path) if sc.path else None,
            "diagram": str(diagram), "fmu": ctx["fmu"], "versions": versions()}
    record = urdf_record(ctx["robot"])  # so `animate` finds the same file from anywhere
    if record is not None:
        meta[URDF_RECORD] = record
    return meta


def _run_into(sc: Scenario, folder: RunFolder, master: Master, ctx: dict[str, Any],
              fmts: tuple[str, ...], plot: bool) -> tuple[Result, dict[str, Any]]:
    """Run, measure, write and report into the run folder's temporary folder."""
    tmp = folder.tmp
    meta = _metadata(sc, master.diagram, ctx)
    meta["formats"] = list(fmts)
    t0 = time.perf_counter()
    stopped: SimulationError | SimulationInterrupted | None = None
    try:
        res = master.run(sc["master"]["duration"], log_to=ParquetLog(tmp / "result.parquet"))
    except (SimulationError, SimulationInterrupted) as exc:
        stopped, res = exc, exc.result
    finally:
        master.diagram.blocks["plant"].close()
    wall = time.perf_counter() - t0
    meta["wall_time_s"] = wall
    meta["engine"] = res.engine
    res.metadata = meta
    if stopped is not None:
        res.error = str(stopped)
    # The streamed log is result.parquet; the other formats are written from it.
    res.save(tmp, formats=fmts, manifest=False)
    rec: dict[str, Any] = {}
    if stopped is None:
        rec = _measure(sc, res, ctx, wall)
        if plot:
            from ..report.figures import run_figures

            rec["figures"] = [str(p.relative_to(tmp)) for p in
                              run_figures(res.decimated(FIGURE_SAMPLES), ctx, tmp, sc.name)]
        atomic_write_text(tmp / "summary.json", json.dumps(rec, indent=1))
    status = ("complete" if stopped is None else
              "interrupted" if isinstance(stopped, SimulationInterrupted) else "failed")
    folder.finish(status, **({} if stopped is None else {"error": str(stopped)}))
    del res  # its time column: a long run's would be held twice by the load below
    final = Result.load(folder.target, partial=True)
    if stopped is not None:
        stopped.result = final
        raise stopped
    return final, rec
