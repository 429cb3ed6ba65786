"""The thesis study on the pool: its runs as Dask tasks, resume, summary, report and checks
(the cases, checks and report text are studies/thesis.py)."""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..results.outputs import (
    ManifestError,
    OutputError,
    atomic_write_json,
    atomic_write_text,
    check_folder,
    now,
    write_manifest,
)
from ..scenario import SCENARIO_DIR, load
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
from .thesis import (
    EXCITATION_CASES,
    INERTIAL_CASES,
    PAYLOAD_CASES,
    RECOMMENDED_CASES,
    THESIS_CASES,
    acceptance,
    report_text,
)

log = logging.getLogger(__name__)


def study_scenario(name: str, duration: float | None = None) -> Any:
    """A shipped scenario of the study, with its duration replaced when one is given."""
    sc = load(SCENARIO_DIR / f"{name}.toml")
    if duration is not None:
        sc = sc.with_changes(master={"duration": duration})
    return sc


def study_task(name: str, out: str, plot: bool, duration: float | None = None,
               engine: str | None = None, run_hash: str | None = None) -> dict[str, Any]:
    """One run of a study, on a worker: a result dict with `status` and the run's record."""
    from ..core.master import SimulationError

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    ident = worker_identity()
    try:
        sc = study_scenario(name, duration)
        rec = run_to_folder(sc, Path(out) / name, plot=plot, engine=engine,
                            run_hash=run_hash)
    except SimulationError as exc:
        return {"status": "failed", "error": str(exc), **ident,
                "wall_time_s": time.perf_counter() - t0}
    except Exception as exc:
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}", **ident,
                "wall_time_s": time.perf_counter() - t0}
    return {"status": "complete", "record": rec, **ident}


def _study_entry_hash(name: str, plot: bool, duration: float | None) -> str:
    sc = study_scenario(name, duration)
    return content_hash({"scenario": scenario_hash(sc.data, sc.path), "plot": plot})


def _reusable(out: Path, name: str, h: str, old: dict[str, Any] | None
              ) -> tuple[dict[str, Any] | None, str | None]:
    """(record, None) of a finished run that --resume can keep: its folder verifies against
    its own manifest (every file's size and SHA-256, status complete) and holds the same
    scenario (the hash in the folder's manifest, or for folders written before it had one,
    in the study manifest's entry of a complete run). Else (None, why not), why None when
    there is no folder or only its scenario changed."""
    folder = out / name
    if not folder.exists():
        return None, None
    try:
        man = check_folder(folder, ["summary.json"])
        rec = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (ManifestError, OSError, ValueError) as exc:
        return None, f"{name}: {getattr(exc, 'detail', exc)}; computed again"
    stored = man.get("hash")
    if stored is None and old is not None:
        entry = next((r for r in old.get("runs", []) if r.get("name") == name), None)
        stored = entry.get("hash") if entry and entry.get("status") == "complete" else None
    if stored != h or not isinstance(rec, dict):
        return None, None
    return rec, None


def study_cases(cases: list[str] | None = None, recommended: bool = True,
                inertial: bool = False) -> list[str]:
    """The runs of a study, in report order: `cases`, or the thesis cases followed (with
    `recommended`) by the recommended-gain, Slotine-Li, payload and excitation runs and
    (with `inertial`) the full inertial adaptation runs."""
    if cases is not None and not cases:
        raise ValueError("run_study: cases is empty (None runs the thesis cases)")
    if inertial and (cases or not recommended):
        raise ValueError("--inertial adds to the full study: it needs the recommended runs "
                         "(its masses-only peers), so not with --thesis-only or cases")
    if cases:
        return list(cases)
    if not recommended:
        return list(THESIS_CASES)
    return [*THESIS_CASES, *RECOMMENDED_CASES, *PAYLOAD_CASES, *EXCITATION_CASES,
            *(INERTIAL_CASES if inertial else [])]


@dataclass
class _StudyRuns:
    """Where every run of a study stands: what its manifest lists after each run ends."""

    out: Path
    names: list[str]                     # every run, in report order
    hashes: dict[str, str]
    started: str
    echo: Any
    status: dict[str, str] = field(default_factory=dict)
    records: dict[str, dict[str, Any]] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    reused: list[str] = field(default_factory=list)
    done: int = 0                        # runs ended or reused, for the [i/n] lines

    def __post_init__(self) -> None:
        self.status = {n: "interrupted" for n in self.names}

    def reuse(self, old: dict[str, Any] | None) -> None:
        """Keep the runs of an earlier study in `out` that --resume may keep."""
        if old is not None and old.get("damaged"):
            self.echo(f"resume: {old['damaged']}: the study's list of runs cannot be "
                      "trusted; each run folder is verified against its own manifest.json "
                      "and reused when intact and of the same scenario")
        for n in self.names:
            rec, why = _reusable(self.out, n, self.hashes[n], old)
            if why is not None:
                self.echo(f"resume: {why}")
            if rec is not None:
                self.records[n] = rec
                self.status[n] = "complete"
                self.reused.append(n)
        if old is not None:
            self.echo(f"resume: {len(self.reused)} of {len(self.names)} runs complete and "
                      f"verified, {len(self.names) - len(self.reused)} to compute")
        self.done = len(self.reused)

    def runs_list(self) -> list[dict[str, Any]]:
        return [{"name": n, "status": self.status[n], "hash": self.hashes[n],
                 **({"error": self.errors[n]} if n in self.errors else {})}
                for n in self.names]

    def checkpoint(self, status: str = "running") -> None:
        """manifest.json as the runs stand (`running` until the study ends)."""
        write_manifest(self.out, status=status, started=self.started, runs=self.runs_list(),
                       kind="study")

    def on_result(self, task: Task, res: dict[str, Any] | None, err: str | None) -> None:
        """One run ended: its line, and the manifest updated."""
        self.done += 1
        n = task.name
        if res is not None and res.get("status") == "complete":
            self.records[n] = res["record"]
            self.status[n] = "complete"
            r = self.records[n]
            self.echo(f"[{self.done}/{len(self.names)}] {n}: rms error "
                      f"{r['rms_error_rad']:.3e} rad ({r['wall_time_s']:.1f} s)")
        else:
            self.status[n] = "failed"
            self.errors[n] = (res or {}).get("error") or err or "failed"
            self.echo(f"[{self.done}/{len(self.names)}] {n}: FAILED: {self.errors[n]}")
        self.checkpoint()

    def recover(self) -> None:
        """Runs a stopped study did not hear back from whose folders finished anyway (during
        the shutdown): complete when the folder verifies and holds this run's scenario, as
        a resume would keep them."""
        for n in self.names:
            if self.status[n] != "interrupted":
                continue
            rec, _ = _reusable(self.out, n, self.hashes[n], None)
            if rec is not None:
                self.records[n] = rec
                self.status[n] = "complete"
                self.echo(f"{n}: finished during the shutdown; kept")

    def missing(self) -> list[str]:
        return [n for n in self.names if self.status[n] != "complete"]


def run_study(out: str | Path, *, jobs: int = 2, plot: bool = True,
              recommended: bool = True, cases: list[str] | None = None,
              echo: Any = log.info, overwrite: bool = False, resume: bool = False,
              scheduler: str | None = None, dashboard_address: str = ":8787",
              progress: bool = False, duration: float | None = None,
              engine: str | None = None, inertial: bool = False) -> dict[str, Any]:
    """Run the study into `out`; writes summary.json, summary.png, report.md, manifest.json
    and one folder per run. A non-empty `out` is refused unless `overwrite` (replaced whole)
    or `resume` (only runs that are not complete, or whose scenario changed, are computed).
    `duration` replaces every scenario's simulated time (quick checks); `engine` ("auto",
    "native", "python"; None: each scenario's `[master] engine`) is every run's master engine
    (not part of a run's hash: the engines agree to 1e-12, so a resume reuses either's).
    `inertial` adds the full inertial adaptation cases (INERTIAL_CASES, checked against
    their masses-only peers of the recommended runs). `echo` takes each progress line
    (default: this module's logger at INFO, which `soacosim` shows on stdout).
    SIGINT/SIGTERM: what finished is written and listed, then StudyInterrupted is raised."""
    out = Path(out)
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    if duration is not None and not duration > 0:
        raise ValueError(f"--duration must be > 0 seconds, got {duration}")
    with stop_signals() as stop:
        outcome = _run_study(out, stop, jobs=jobs, plot=plot, cases=study_cases(
            cases, recommended, inertial), scheduler=scheduler, echo=echo,
            overwrite=overwrite, resume=resume, dashboard_address=dashboard_address,
            progress=progress, duration=duration, engine=engine)
    if stop.signum is not None:
        raise StudyInterrupted(stop.signum, outcome)
    return outcome


def _run_study(out: Path, stop: StopSignals, *, jobs: int, plot: bool, cases: list[str],
               scheduler: str | None, echo: Any, overwrite: bool, resume: bool,
               dashboard_address: str, progress: bool, duration: float | None,
               engine: str | None) -> dict[str, Any]:
    """run_study's stages, with SIGINT/SIGTERM recorded in `stop`: nothing in `out` is
    changed until the cluster is up (or a signal came first)."""
    # Loading every scenario first: a bad case name fails before any work.
    hashes = {n: _study_entry_hash(n, plot, duration) for n in cases}
    old = check_study_target(out, overwrite=overwrite, resume=resume)
    if old is not None and old.get("kind") not in (None, "study"):
        raise OutputError(f"--out {out}: holds a {old.get('kind')}, not a study")
    runs = _StudyRuns(out, cases, hashes, now(), echo)
    t0 = time.perf_counter()
    if resume:  # (with --overwrite the old folder, not yet removed, is not reused)
        runs.reuse(old)
    todo = [n for n in cases if n not in runs.records]
    tasks = [Task(n, ("soacosim-study", i), study_task,
                  (n, str(out.resolve()), plot, duration, engine, hashes[n]))
             for i, n in enumerate(todo)]
    ready = []

    def on_ready() -> None:
        make_study_target(out, overwrite=overwrite)
        runs.checkpoint()
        ready.append(True)

    ex = execute(tasks, workers=jobs, scheduler=scheduler, dashboard_address=dashboard_address,
                 echo=echo, progress=progress, label="runs", on_result=runs.on_result,
                 on_ready=on_ready, stop=stop)
    if not ready:  # stopped before the cluster was up
        on_ready()
    remove_stale_temporaries(out)
    runs.recover()
    sim_wall = time.perf_counter() - t0
    everything, checks = _write_study_files(runs, plot, stop.signum is not None, sim_wall)
    final = ("interrupted" if stop.signum is not None else
             "failed" if runs.missing() else "complete")
    runs.checkpoint(final)
    return {"records": everything, "checks": checks,
            "wall_time_s": time.perf_counter() - t0, "simulation_wall_time_s": sim_wall,
            "computed": [n for n in todo if n in ex.results or n in ex.errors],
            "reused": runs.reused, "failed": dict(runs.errors),
            "not_complete": runs.missing(), "worker_deaths": ex.deaths,
            "status": final}


def _write_study_files(runs: _StudyRuns, plot: bool, interrupted: bool, sim_wall: float
                       ) -> tuple[list[dict[str, Any]], dict[str, bool]]:
    """summary.json, summary.png, report.md and (when it ran to the end) report.html of the
    runs that are complete; returns their records and the study's checks."""
    out = runs.out
    # One summary of every controller (field `controller`), thesis cases first: the
    # report's table and checks compare each adaptive law with CTC in the same case.
    everything = [runs.records[n] for n in runs.names if n in runs.records]
    atomic_write_json(out / "summary.json", everything)
    (out / "summary_recommended.json").unlink(missing_ok=True)  # written by earlier versions
    figures = []
    if plot and not interrupted and everything:
        from ..report.figures import summary_figure

        figures.append(summary_figure(everything, out / "summary.png").name)
    else:
        (out / "summary.png").unlink(missing_ok=True)
    checks = acceptance(everything)
    report = report_text(everything, [], checks, figures, sim_wall)
    missing = runs.missing()
    if missing:
        report += ("\n## Not complete\n\n" + "".join(
            f"- {n}: {runs.status[n]}" + (f" ({runs.errors[n]})" if n in runs.errors else "")
            + "\n" for n in missing))
    atomic_write_text(out / "report.md", report)
    if not interrupted:
        # the same results as a page, beside report.md: figures, checks and animations
        from ..report.html import write_report_html

        write_report_html(out, everything, checks, title=report.splitlines()[0].lstrip("# "),
                          animate=plot)
    return everything, checks
