"""Simulation results: time + named signals, saved as Parquet (the default: compressed,
columnar, streamed to disk in row groups while the run goes), CSV and .mat, with
metadata.json. Every file is written under a temporary name and renamed when complete
(results/outputs.py); `Result.load(dir)` reads any of them back bit for bit."""

from __future__ import annotations

import json
import platform
import re
import subprocess
import sys
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from .outputs import (
    AtomicFile,
    ManifestError,
    atomic_file,
    atomic_write_text,
    check_folder,
    record_files,
)

RESULT_FORMATS = ("parquet", "csv", "mat")
DEFAULT_FORMATS = ("parquet",)
# Samples per Parquet row group, and per chunk the master hands over: 16384 rows of 60
# float64 columns are 8 MB, the only log memory a streamed run holds.
CHUNK_ROWS = 16384
# Upper bounds of the bytes one logged value takes on disk, for the free-space check:
# Parquet and .mat store float64 (compressed, never larger than raw plus headers), CSV
# writes up to 24 characters and a separator ("%.17g").
BYTES_PER_VALUE = {"parquet": 8.2, "mat": 8.2, "csv": 25.0}


def parse_formats(value: str | Iterable[str], what: str = "--format") -> tuple[str, ...]:
    """'parquet,csv' or ["parquet", "csv"] -> ("parquet", "csv"); a ValueError names
    `what` and the allowed values."""
    items = value.split(",") if isinstance(value, str) else value
    if not isinstance(items, Iterable):
        raise ValueError(f"{what} must be a list of formats ({', '.join(RESULT_FORMATS)}), "
                         f"got {value!r}")
    out: list[str] = []
    for item in items:
        name = item.strip().lower() if isinstance(item, str) else item
        if name not in RESULT_FORMATS:
            raise ValueError(f"{what}: unknown result format {item!r}; allowed: "
                             f"{', '.join(RESULT_FORMATS)}")
        if name not in out:
            out.append(name)
    if not out:
        raise ValueError(f"{what}: no result format given; allowed: {', '.join(RESULT_FORMATS)}")
    return tuple(out)


def _signal_columns(names: list[str]) -> dict[str, list[str]]:
    """Flat column names (`block.port[i]`) grouped by signal, in order."""
    groups: dict[str, list[str]] = {}
    for name in names:
        groups.setdefault(name.rsplit("[", 1)[0], []).append(name)
    return groups


class ParquetSignals(Mapping[str, np.ndarray]):
    """The signals of a Parquet log, read from disk when asked for (one signal at a time,
    row group by row group): a long run's log never has to fit in memory at once."""

    def __init__(self, path: str | Path, columns: dict[str, list[str]], rows: int,
                 dtypes: Mapping[str, np.dtype] | None = None) -> None:
        self.path = Path(path)
        self.columns = columns
        self.rows = rows
        self.dtypes = dict(dtypes or {})  # the signals not of float64, by key

    def dtype(self, key: str) -> np.dtype:
        return self.dtypes.get(key, np.dtype(np.float64))

    def __getitem__(self, key: str) -> np.ndarray:
        out = np.empty((self.rows, len(self.columns[key])), self.dtype(key))
        r0 = 0
        for block in self.blocks([key]):
            r1 = r0 + block[key].shape[0]
            out[r0:r1] = block[key]
            r0 = r1
        return out

    def blocks(self, keys: Iterable[str]) -> Iterator[dict[str, np.ndarray]]:
        """The signals `keys` one row group at a time, {key: (rows of the group, width)}:
        a pass over a long log holds one row group of the signals it reads, never more."""
        import pyarrow.parquet as pq

        keys = list(keys)
        pf = pq.ParquetFile(self.path)
        for g in range(pf.num_row_groups):
            tab = pf.read_row_group(g, columns=[c for k in keys for c in self.columns[k]],
                                    use_threads=False)
            block = {}
            for k in keys:
                cols = self.columns[k]
                block[k] = np.empty((tab.num_rows, len(cols)), self.dtype(k))
                for j, c in enumerate(cols):
                    block[k][:, j] = tab.column(c).to_numpy()
            del tab
            yield block

    def __iter__(self) -> Iterator[str]:
        return iter(self.columns)

    def __len__(self) -> int:
        return len(self.columns)

    def __contains__(self, key: object) -> bool:
        return key in self.columns

    def __repr__(self) -> str:
        return f"ParquetSignals({str(self.path)!r}, {list(self.columns)})"


class ParquetLog:
    """The master's log sink (cosim.master.LogSink): each chunk becomes one row group of
    `path` (zstd level 1 after a byte-stream split: float64 kept exactly in about half the
    raw size; a higher level saves under 1 % and costs twice the time),
    written under a temporary name and renamed by `close`. An OSError while writing is an
    OutputError naming `path`, and the temporary file is removed."""

    def __init__(self, path: str | Path, chunk_rows: int = CHUNK_ROWS) -> None:
        self.path = Path(path)
        self.chunk_rows = int(chunk_rows)
        self.rows = 0
        self.names: list[str] = []
        self._file: AtomicFile | None = None
        self._writer: Any = None
        self._schema: Any = None

    def open(self, columns: list[str], dtypes: Mapping[str, np.dtype] | None = None
             ) -> None:
        """Start the file of these flat columns ("time" first); `dtypes`: the columns
        stored in another type than float64 (int32 or bool, an FMU's Integer or Boolean
        port), by name."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.names = list(columns)
        self._dtypes = [np.dtype((dtypes or {}).get(n, np.float64)) for n in self.names]
        self._schema = pa.schema([(n, pa.from_numpy_dtype(d))
                                  for n, d in zip(self.names, self._dtypes, strict=True)])
        # Byte-stream split is a floating-point encoding.
        split = [n for n, d in zip(self.names, self._dtypes, strict=True) if d.kind == "f"]
        self._file = AtomicFile(self.path)
        self._file.fh.close()  # pyarrow writes the temporary file natively (no GIL)
        try:
            self._writer = pq.ParquetWriter(
                str(self._file.tmp), self._schema, compression="zstd", compression_level=1,
                use_dictionary=False, use_byte_stream_split=split, write_statistics=False)
        except OSError as exc:
            self.abort()
            raise self._file.error(exc) from exc

    def write(self, times: np.ndarray, rows: np.ndarray) -> None:
        import pyarrow as pa

        assert self._writer is not None and self._file is not None
        cols = np.ascontiguousarray(rows.T)  # one copy per chunk: a column per array
        arrays = [pa.array(times)] + [pa.array(c if d.kind == "f" else c.astype(d))
                                      for c, d in zip(cols, self._dtypes[1:], strict=True)]
        try:
            self._writer.write_batch(pa.RecordBatch.from_arrays(arrays, schema=self._schema),
                                     row_group_size=max(len(times), 1))
        except OSError as exc:
            err = self._file.error(exc)
            self.abort()
            raise err from exc
        self.rows += len(times)

    def finish(self) -> Path:
        """Finish the file and rename it into place."""
        assert self._writer is not None and self._file is not None
        try:
            self._writer.close()
        except OSError as exc:
            err = self._file.error(exc)
            self.abort()
            raise err from exc
        self._writer = None
        self._file.commit()
        self._file = None
        return self.path

    def close(self) -> Result:
        """Finish the file; the log as a Result read from it."""
        return Result.load_parquet(self.finish())

    def abort(self) -> None:
        """Drop the file being written (after an error): nothing truncated is left."""
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:  # noqa: BLE001 - the file is removed either way
                pass
            self._writer = None
        if self._file is not None:
            self._file.discard()
            self._file = None


class ResultFileError(ValueError):
    """A result file (result.parquet, metadata.json, ...) that cannot be read as one: the
    message names the file and what is wrong with it."""


def _read_metadata(path: Path) -> dict[str, Any]:
    """metadata.json: a JSON object, else ResultFileError naming the file."""
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ResultFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:  # not UTF-8, not JSON
        raise ResultFileError(f"{path}: not valid JSON (truncated or damaged: {exc}); run the "
                              f"scenario again to write it") from None
    if not isinstance(meta, dict):
        raise ResultFileError(f"{path}: holds a JSON {type(meta).__name__}, not the object "
                              f"(scenario, versions, ...) a run writes; damaged or not a "
                              f"run's metadata") from None
    return meta


@dataclass
class Result:
    """`time` (N,) and `signals` {"block.port": (N, width)}; `error` is set when the run
    stopped early (the log then ends at the failing instant). `signals` is a dict, or a
    ParquetSignals that reads each signal from the log file when asked for. `engine` says
    which engine ran (cosim.Master's `engine`): "native", "mixed" (native, with blocks that
    have no native kernel called back in Python) or "python"."""

    time: np.ndarray
    signals: Mapping[str, np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    engine: str = "python"

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; signals: {', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def _repr_html_(self) -> str:
        """The notebook view: a summary table (duration, step, engine, signals and their
        widths) and the tracking error q_d - q as an inline figure (results/display.py)."""
        from .display import summary_html

        return summary_html(self)

    def widths(self) -> dict[str, int]:
        if isinstance(self.signals, ParquetSignals):
            return {k: len(v) for k, v in self.signals.columns.items()}
        return {k: int(v.shape[1]) for k, v in self.signals.items()}

    def column_names(self) -> list[str]:
        """Flat column names: "time", then `block.port[i]` (1-based)."""
        return ["time"] + [f"{key}[{i + 1}]" for key, w in self.widths().items()
                           for i in range(w)]

    def columns(self) -> tuple[list[str], np.ndarray]:
        """Flat column names (`block.port[i]`, 1-based) and the (N, 1 + total) table."""
        return self.column_names(), np.hstack(
            [self.time[:, None], *(self.signals[k] for k in self.signals)])

    def chunks(self, rows: int = CHUNK_ROWS) -> Iterator[np.ndarray]:
        """The (n, 1 + total) table in pieces of at most `rows` rows; a Parquet-backed
        result is read row group by row group, never whole."""
        if isinstance(self.signals, ParquetSignals):
            import pyarrow.parquet as pq

            # One row group at a time (the streamed log's chunks): bounded memory.
            pf = pq.ParquetFile(self.signals.path)
            names = self.column_names()
            for g in range(pf.num_row_groups):
                tab = pf.read_row_group(g, columns=names, use_threads=False)
                block = np.empty((tab.num_rows, len(names)))
                for j, name in enumerate(names):
                    block[:, j] = tab.column(name).to_numpy()
                del tab
                for a in range(0, block.shape[0], rows):
                    yield block[a:a + rows]
            return
        for a in range(0, self.time.size, rows):
            b = a + rows
            yield np.hstack([self.time[a:b, None], *(v[a:b] for v in self.signals.values())])

    def blocks(self, keys: Iterable[str], rows: int = CHUNK_ROWS
               ) -> Iterator[tuple[np.ndarray, dict[str, np.ndarray]]]:
        """The signals `keys` piece by piece in time order, (time, {key: (n, width)}): a
        Parquet-backed result row group by row group (the streamed log's chunks), one in
        memory in pieces of at most `rows` rows. What a pass over a long run holds at once
        does not grow with the run's length."""
        keys = list(keys)
        missing = [k for k in keys if k not in self.signals]
        if missing:
            raise KeyError(f"no signal {missing[0]!r}; signals: {', '.join(self.signals)}")
        if isinstance(self.signals, ParquetSignals):
            r0 = 0
            for block in self.signals.blocks(keys):
                n = next(iter(block.values())).shape[0] if block else 0
                yield self.time[r0:r0 + n], block
                r0 += n
            return
        for a in range(0, self.time.size, rows):
            yield self.time[a:a + rows], {k: self.signals[k][a:a + rows] for k in keys}

    def decimated(self, max_samples: int) -> Result:
        """Every k-th sample (and the last), at most about `max_samples` of them: for
        figures of a long run. The values kept are the logged ones."""
        n = self.time.size
        if n <= max_samples:
            return self
        step = -(-n // max_samples)
        idx = np.unique(np.r_[np.arange(0, n, step), n - 1])
        return Result(self.time[idx], _Decimated(self.signals, idx), dict(self.metadata),
                      self.error, self.engine)

    def save(self, directory: str | Path, stem: str = "result",
             formats: Iterable[str] = RESULT_FORMATS, *, manifest: bool = True
             ) -> dict[str, Path]:
        """Write `stem`.parquet, `stem`.csv, `stem`.mat (those of `formats`) and
        metadata.json into `directory`, each atomically, and (with `manifest`) list them in
        the folder's manifest.json, so that `Result.load` can verify them. The owner of a
        run folder (RunFolder) passes manifest=False: it writes the manifest itself."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        fmts = parse_formats(list(formats), "formats") if formats else ()
        files: dict[str, Path] = {}
        for fmt in fmts:
            path = out / f"{stem}.{fmt}"
            files[fmt] = path
            if isinstance(self.signals, ParquetSignals) and fmt == "parquet" and \
                    self.signals.path.resolve() == path.resolve():
                continue  # the streamed log is that file already
            {"parquet": self._save_parquet, "csv": self._save_csv,
             "mat": self._save_mat}[fmt](path)
        meta_path = out / "metadata.json"
        meta = dict(self.metadata)
        meta.setdefault("versions", versions())
        meta["engine"] = self.engine
        meta["error"] = self.error
        meta["signals"] = self.widths()
        meta["samples"] = int(self.time.size)
        meta["formats"] = list(fmts)
        atomic_write_text(meta_path, json.dumps(_finite_or_null(meta), indent=1,
                                                default=_jsonable, allow_nan=False))
        files["metadata"] = meta_path
        if manifest:
            record_files(out, [p.name for p in files.values()])
        return files

    def _save_parquet(self, path: Path) -> None:
        sink = ParquetLog(path)
        dtypes = {f"{key}[{i + 1}]": self.signals[key].dtype for key in self.signals
                  if self.signals[key].dtype != np.float64
                  for i in range(self.signals[key].shape[1])}
        sink.open(self.column_names(), dtypes)
        try:
            for chunk in self.chunks():
                sink.write(chunk[:, 0], chunk[:, 1:])
        except BaseException:
            sink.abort()
            raise
        sink.finish()

    def _save_csv(self, path: Path) -> None:
        with atomic_file(path, "w") as fh:
            fh.write(",".join(self.column_names()) + "\n")
            for chunk in self.chunks():
                np.savetxt(fh, chunk, delimiter=",", fmt="%.17g")

    def _save_mat(self, path: Path) -> None:
        from scipy.io import savemat

        mat: dict[str, Any] = {"time": self.time}
        names = []
        for key in self.signals:
            var = matlab_name(key, set(mat) | {"signal_names", "variable_names"})
            mat[var] = self.signals[key]
            names.append(var)
        mat["signal_names"] = np.array(list(self.signals), dtype=object)
        mat["variable_names"] = np.array(names, dtype=object)
        with atomic_file(path, "wb") as fh:
            savemat(fh, mat, long_field_names=True, do_compression=True)

    @classmethod
    def load(cls, directory: str | Path, format: str | None = None, *, verify: bool = True,
             partial: bool = False) -> Result:
        """A saved result: `format` ("parquet", "csv", "mat"), or the first of those the
        folder holds; metadata.json (when there) gives `metadata` and `error`.

        The folder is checked against its manifest.json first (outputs.check_folder): every
        file it lists has the listed size and SHA-256, the files read are listed, and the
        run finished (`complete`; with `partial` also `failed` or `interrupted`, whose
        partial log is kept). Anything else is a ManifestError naming the file.
        `verify=False` reads the files unchecked (a folder from elsewhere, on purpose)."""
        d = Path(directory)
        meta_path = d / "metadata.json"
        if format is None:
            format = next((f for f in RESULT_FORMATS if (d / f"result.{f}").exists()), None)
            if format is None:
                raise FileNotFoundError(f"{d}: no result.parquet, result.csv or result.mat")
        elif format not in RESULT_FORMATS:
            raise ValueError(f"format {format!r}; allowed: {', '.join(RESULT_FORMATS)}")
        path = d / f"result.{format}"
        if verify:
            statuses = ("complete", "failed", "interrupted") if partial else ("complete",)
            try:
                check_folder(d, [path.name, *(["metadata.json"] if meta_path.exists()
                                              else [])], statuses=statuses)
            except ManifestError as exc:
                hint = ("Result.load(..., partial=True) reads the partial log of a run that "
                        "did not finish" if exc.unfinished else
                        "Result.load(..., verify=False) reads the files unchecked")
                raise ManifestError(f"{exc}; refused ({hint})", detail=str(exc),
                                    unfinished=exc.unfinished) from None
        meta = _read_metadata(meta_path) if meta_path.exists() else {}
        if format == "parquet":
            res = cls.load_parquet(path)
        elif format == "csv":
            res = cls.load_csv(path)
        else:
            res = cls.load_mat(path, meta.get("signals"))
        res.metadata = meta
        res.error = meta.get("error")
        res.engine = meta.get("engine", "python")
        return res

    @classmethod
    def load_parquet(cls, path: str | Path) -> Result:
        """A Parquet log: `time` read now, the signals when asked for."""
        import pyarrow.parquet as pq

        path = Path(path)
        try:
            pf = pq.ParquetFile(path)
            names = pf.schema_arrow.names
            # Row group by row group into one array: the whole column as an Arrow table and
            # its copy would hold the time of a long run twice.
            time = np.empty(pf.metadata.num_rows)
            r0 = 0
            for g in range(pf.num_row_groups):
                part = pf.read_row_group(g, columns=["time"], use_threads=False).column("time")
                time[r0:r0 + len(part)] = part.to_numpy()
                r0 += len(part)
        except (OSError, ValueError, KeyError) as exc:  # pyarrow's ArrowInvalid, ...
            raise ResultFileError(f"{path}: not a readable Parquet log (truncated or damaged: "
                                  f"{' '.join(str(exc).split())[:200]}); run the scenario "
                                  f"again to write it") from None
        columns = _signal_columns(names[1:])
        types = {n: pf.schema_arrow.field(n).type.to_pandas_dtype() for n in names[1:]}
        dtypes = {k: np.dtype(types[cols[0]]) for k, cols in columns.items()
                  if np.dtype(types[cols[0]]) != np.float64}
        return cls(time, ParquetSignals(path, columns, int(time.size), dtypes))

    @classmethod
    def load_mat(cls, path: str | Path, widths: dict[str, int] | None = None) -> Result:
        """A .mat written by `save` (`widths` from metadata.json shapes empty logs)."""
        from scipy.io import loadmat

        mat = loadmat(path)
        names = [str(np.asarray(x).ravel()[0]) for x in np.asarray(mat["signal_names"]).ravel()]
        vars_ = [str(np.asarray(x).ravel()[0]) for x in
                 np.asarray(mat["variable_names"]).ravel()]
        time = np.asarray(mat["time"], dtype=float).ravel()
        signals = {}
        for name, var in zip(names, vars_, strict=True):
            arr = np.asarray(mat[var], dtype=float)
            width = (widths or {}).get(name, arr.shape[1] if arr.ndim == 2 else 1)
            signals[name] = arr.reshape(time.size, width)
        return cls(time, signals)

    @classmethod
    def load_csv(cls, path: str | Path) -> Result:
        """Read a CSV written by `save` back into a Result."""
        path = Path(path)
        with path.open() as fh:
            header = fh.readline().strip().split(",")
            has_rows = bool(fh.readline())
        # A run that stopped before its first sample has a header only.
        table = (np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2) if has_rows
                 else np.empty((0, len(header))))
        signals: dict[str, list[int]] = {}
        for j, name in enumerate(header[1:], start=1):
            base = name.rsplit("[", 1)[0]
            signals.setdefault(base, []).append(j)
        return cls(np.ascontiguousarray(table[:, 0]),
                   {k: np.ascontiguousarray(table[:, v]) for k, v in signals.items()})


class _Decimated(Mapping[str, np.ndarray]):
    """Signals at the sample indices `idx` of another Result's signals, read when asked."""

    def __init__(self, signals: Mapping[str, np.ndarray], idx: np.ndarray) -> None:
        self.signals, self.idx = signals, idx

    def __getitem__(self, key: str) -> np.ndarray:
        if not isinstance(self.signals, ParquetSignals):
            return np.ascontiguousarray(self.signals[key][self.idx])
        # A log on disk: the kept rows of each row group, never the whole signal.
        parts = [np.empty((0, len(self.signals.columns[key])))]
        r0 = 0
        for block in self.signals.blocks([key]):
            n = block[key].shape[0]
            a, b = np.searchsorted(self.idx, [r0, r0 + n])
            parts.append(block[key][self.idx[a:b] - r0])
            r0 += n
        return np.concatenate(parts)

    def __iter__(self) -> Iterator[str]:
        return iter(self.signals)

    def __len__(self) -> int:
        return len(self.signals)

    def __contains__(self, key: object) -> bool:
        return key in self.signals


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
    """Python, platform, commit and package versions (looked up once per process: a
    study's worker runs many runs, and the lookups cost more than a native run)."""
    global _VERSIONS
    if _VERSIONS is None:
        _VERSIONS = _versions()
    return dict(_VERSIONS)


_VERSIONS: dict[str, str] | None = None


def _versions() -> dict[str, str]:
    info = {"python": sys.version.split()[0], "platform": platform.platform(),
            "commit": git_commit()}
    for pkg in ("soacosim", "numpy", "scipy", "fmpy", "control", "matplotlib"):
        try:
            info[pkg] = importlib_metadata.version(pkg)
        except importlib_metadata.PackageNotFoundError:
            info[pkg] = "not installed"
    return info
