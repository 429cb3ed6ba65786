"""Simulation results: time + named signals, saved as CSV, .mat and metadata.json."""

from __future__ import annotations

import json
import platform
import re
import subprocess
import sys
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Result:
    """`time` (N,) and `signals` {"block.port": (N, width)}; `error` is set when the run
    stopped early (the log then ends at the failing instant)."""

    time: np.ndarray
    signals: dict[str, np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)
    error: str | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; signals: {', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def columns(self) -> tuple[list[str], np.ndarray]:
        """Flat column names (`block.port[i]`, 1-based) and the (N, 1 + total) table."""
        names = ["time"]
        cols = [self.time[:, None]]
        for key, arr in self.signals.items():
            names += [f"{key}[{i + 1}]" for i in range(arr.shape[1])]
            cols.append(arr)
        return names, np.hstack(cols)

    def save(self, directory: str | Path, stem: str = "result") -> dict[str, Path]:
        """Write `stem`.csv, `stem`.mat and metadata.json into `directory`."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        names, table = self.columns()
        csv_path = out / f"{stem}.csv"
        np.savetxt(csv_path, table, delimiter=",", header=",".join(names), comments="",
                   fmt="%.17g")
        mat_path = out / f"{stem}.mat"
        from scipy.io import savemat

        mat: dict[str, Any] = {"time": self.time}
        names = []
        for key, arr in self.signals.items():
            var = matlab_name(key, set(mat) | {"signal_names", "variable_names"})
            mat[var] = arr
            names.append(var)
        mat["signal_names"] = np.array(list(self.signals), dtype=object)
        mat["variable_names"] = np.array(names, dtype=object)
        savemat(mat_path, mat, long_field_names=True, do_compression=True)
        meta_path = out / "metadata.json"
        meta = dict(self.metadata)
        meta.setdefault("versions", versions())
        meta["error"] = self.error
        meta["signals"] = {k: int(v.shape[1]) for k, v in self.signals.items()}
        meta["samples"] = int(self.time.size)
        meta_path.write_text(json.dumps(_finite_or_null(meta), indent=1, default=_jsonable,
                                        allow_nan=False))
        return {"csv": csv_path, "mat": mat_path, "metadata": meta_path}

    @classmethod
    def load_csv(cls, path: str | Path) -> Result:
        """Read a CSV written by `save` back into a Result."""
        path = Path(path)
        with path.open() as fh:
            header = fh.readline().strip().split(",")
        with path.open() as fh:
            has_rows = len(fh.readlines()) > 1
        # A run that stopped before its first sample has a header only.
        table = (np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2) if has_rows
                 else np.empty((0, len(header))))
        signals: dict[str, list[int]] = {}
        for j, name in enumerate(header[1:], start=1):
            base = name.rsplit("[", 1)[0]
            signals.setdefault(base, []).append(j)
        return cls(table[:, 0], {k: table[:, v] for k, v in signals.items()})


def matlab_name(signal: str, taken: set[str] | frozenset[str] = frozenset()) -> str:
    """'ctc.tau' -> 'ctc_tau': a valid MATLAB identifier (ASCII, <= 63 characters), made
    unique against `taken` with a numeric suffix."""
    name = re.sub(r"\W", "_", signal, flags=re.ASCII)
    name = (name if name[:1].isalpha() else f"s_{name}")[:63]
    base, i = name, 2
    while name in taken:
        suffix = f"_{i}"
        name = base[: 63 - len(suffix)] + suffix
        i += 1
    return name


def _finite_or_null(obj: Any) -> Any:
    """NaN and inf become null: JSON has no such numbers."""
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_or_null(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite_or_null(obj.tolist())
    return obj


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


def git_commit() -> str:
    """The commit of the source tree this package runs from, if it is a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def versions() -> dict[str, str]:
    info = {"python": sys.version.split()[0], "platform": platform.platform(),
            "commit": git_commit()}
    for pkg in ("soacosim", "numpy", "scipy", "fmpy", "control", "matplotlib"):
        try:
            info[pkg] = importlib_metadata.version(pkg)
        except importlib_metadata.PackageNotFoundError:
            info[pkg] = "not installed"
    return info
