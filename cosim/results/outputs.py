"""Owned, atomic outputs: every file is written under a temporary name and renamed when
complete; every output folder carries `manifest.json` saying what it holds and whether the
work that wrote it finished.

The contract, so that nothing a run wrote is lost and no failure goes unsaid:
- `manifest.json`: `status` ("running" while work is under way, then "complete", "failed"
  or "interrupted"), `command`, `version`, `started`, `finished`, `files` (a list of
  `{path, size, sha256}`, paths relative to the folder, POSIX separators) and, for a study,
  `runs` (a list of `{name, status}`, plus any fields the study adds), and
  `manifest_sha256`, the SHA-256 of all the other fields (so that the manifest itself is
  checked too).
- What reads a folder checks it first (`check_folder`): every listed file's size and
  SHA-256, the files it reads listed, the status; a disagreement is a ManifestError
  naming the file.
- A single run is written into a fresh temporary folder beside its target
  (`.<name>.tmp-<pid>`) and renamed into place when it ends, whatever its outcome.
- A target that exists and is not empty is refused (`OutputExistsError`) unless the caller
  asks to overwrite (the old folder is replaced whole) or to resume (studies).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import re
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Iterator
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import IO, Any

MANIFEST = "manifest.json"
# The manifest's own checksum: the SHA-256 of its other fields (see _self_hash).
SELF_HASH = "manifest_sha256"
STATUSES = ("running", "complete", "failed", "interrupted")
MODES = ("new", "overwrite", "resume")


class OutputError(OSError):
    """An output could not be written; the message names the file and the reason."""


class OutputRefused(OutputError):
    """An output folder refused before any work: it cannot be written, or has no room."""


class OutputExistsError(OutputRefused):
    """The target folder exists and is not empty, and neither overwrite nor resume was
    asked for."""


class ManifestError(ValueError):
    """A folder's files disagree with its manifest (or it has none that can be trusted):
    the message names the file and what differs. `detail` is that without a caller's hint
    of what to do; `unfinished` says the files agree but the work did not finish."""

    def __init__(self, message: str, *, detail: str | None = None,
                 unfinished: bool = False) -> None:
        super().__init__(message)
        self.detail = detail if detail is not None else message
        self.unfinished = unfinished


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _os_error(path: Path, exc: OSError) -> OutputError:
    code = exc.errno
    if code is None:  # pyarrow's OSError carries the errno in its text only
        found = re.search(r"\[errno (\d+)\]", str(exc))
        code = int(found.group(1)) if found else None
    reason = os.strerror(code) if code else (exc.strerror or str(exc))
    return OutputError(code, f"cannot write {path}: {reason}")


class AtomicFile:
    """A file written under a temporary name beside `path` and renamed to `path` by
    `commit()`; `discard()` removes it. For files written over a long time (a streamed
    log): an OSError from `commit` is an OutputError naming `path`, and leaves no file."""

    def __init__(self, path: str | Path, mode: str = "wb") -> None:
        self.path = Path(path)
        self.tmp = _tmp_name(self.path)
        try:
            self.fh: IO[Any] = open(self.tmp, mode)  # noqa: SIM115 - closed by commit/discard
        except OSError as exc:
            raise _os_error(self.path, exc) from exc

    def commit(self) -> Path:
        try:
            if not self.fh.closed:
                self.fh.flush()
                os.fsync(self.fh.fileno())
                self.fh.close()
            else:  # written through another handle (a native writer): sync it too
                fd = os.open(self.tmp, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
            os.replace(self.tmp, self.path)
        except OSError as exc:
            self.discard()
            raise _os_error(self.path, exc) from exc
        return self.path

    def discard(self) -> None:
        with contextlib.suppress(OSError):
            self.fh.close()
        self.tmp.unlink(missing_ok=True)

    def error(self, exc: OSError) -> OutputError:
        """`exc` (raised while writing) as an OutputError naming the file."""
        return exc if isinstance(exc, OutputError) else _os_error(self.path, exc)


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside `path`; rename it to `path` when the block ends without
    an exception. On any error the temporary file is removed (no truncated file is left)
    and an OSError becomes an OutputError naming `path`."""
    af = AtomicFile(path, mode)
    try:
        yield af.fh
    except OSError as exc:
        af.discard()
        raise af.error(exc) from exc
    except BaseException:
        af.discard()
        raise
    af.commit()


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write `data` to `path` under a temporary name and rename it into place: a reader
    never sees a partial file. Returns the path."""
    with atomic_file(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """`atomic_write_bytes` of `text` in UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    """`obj` as indented JSON, written atomically; NaN and infinity are refused (strict
    JSON readers reject them)."""
    return atomic_write_text(path, json.dumps(obj, indent=1, allow_nan=False) + "\n")


def sha256_file(path: str | Path) -> str:
    """The SHA-256 hex digest of a file, read in 1 MiB pieces (a manifest's `sha256`)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_entries(folder: str | Path) -> list[dict[str, Any]]:
    """`{path, size, sha256}` of every file in `folder`, recursively, except the folder's
    own manifest, temporary files, and subfolders that carry a manifest of their own (a
    study's runs list themselves)."""
    folder = Path(folder)
    out: list[dict[str, Any]] = []

    def walk(d: Path) -> None:
        for p in sorted(d.iterdir()):
            if p.name.startswith(".") and ".tmp-" in p.name:
                continue
            if p.is_dir():
                if not (p / MANIFEST).exists():
                    walk(p)
            elif p.is_file() and not (d == folder and p.name == MANIFEST):
                out.append({"path": p.relative_to(folder).as_posix(),
                            "size": p.stat().st_size, "sha256": sha256_file(p)})

    walk(folder)
    return out


def now() -> str:
    """Local time, ISO 8601 with the UTC offset, to the second."""
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


@functools.cache
def package_version() -> str:
    try:
        return importlib_metadata.version("soacosim")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def command_line() -> str:
    """The command that is running, as the user typed it (best effort)."""
    prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "python"
    return " ".join([prog, *sys.argv[1:]])


def write_manifest(folder: str | Path, *, status: str, started: str,
                   command: str | None = None, finished: str | None = None,
                   runs: list[dict[str, Any]] | None = None,
                   **extra: Any) -> dict[str, Any]:
    """Write `folder/manifest.json` atomically, listing the files the folder holds now."""
    if status not in STATUSES:
        raise ValueError(f"manifest status {status!r}; allowed: {', '.join(STATUSES)}")
    folder = Path(folder)
    man: dict[str, Any] = {
        "status": status,
        "command": command if command is not None else command_line(),
        "version": package_version(),
        "started": started,
        "finished": finished if finished is not None else (None if status == "running"
                                                           else now()),
        "files": file_entries(folder),
    }
    if runs is not None:
        man["runs"] = runs
    man.update(extra)
    return _write(folder, man)


def _self_hash(man: dict[str, Any]) -> str:
    """SHA-256 of the manifest's own fields (all but this one), in canonical JSON: a flipped
    bit anywhere in manifest.json, even in a field nothing else checks, is seen."""
    body = {k: v for k, v in man.items() if k != SELF_HASH}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _write(folder: Path, man: dict[str, Any]) -> dict[str, Any]:
    man = {k: v for k, v in man.items() if k != SELF_HASH}
    man[SELF_HASH] = _self_hash(man)
    atomic_write_json(folder / MANIFEST, man)
    return man


def refresh_manifest(folder: str | Path) -> dict[str, Any] | None:
    """Re-list the files of a finished folder in its manifest (after a page or figure was
    added to it), keeping every other field; None when the folder has no manifest."""
    folder = Path(folder)
    man = read_manifest(folder)
    if man is None:
        return None
    man["files"] = file_entries(folder)
    return _write(folder, man)


def record_files(folder: str | Path, names: list[str]) -> dict[str, Any] | None:
    """List `names` (files just written into `folder`) in its manifest: a new `complete`
    manifest listing them when there is none (or it cannot be read), else the old one with
    their entries renewed and the others kept as they were. A manifest that says `running`
    belongs to work under way, which lists its files itself: it is left alone (None)."""
    folder = Path(folder)
    old = read_manifest(folder)
    if old is not None and old.get("status") == "running":
        return None
    fresh = {}
    for name in names:
        p = folder / name
        fresh[name] = {"path": name, "size": p.stat().st_size, "sha256": sha256_file(p)}
    if old is None or not isinstance(old.get("files"), list):
        old = {"status": "complete", "command": command_line(), "version": package_version(),
               "started": now(), "finished": now(), "files": []}
    kept = [e for e in old["files"] if isinstance(e, dict) and e.get("path") not in fresh]
    old["files"] = sorted([*kept, *fresh.values()], key=lambda e: str(e.get("path")))
    return _write(folder, old)


def read_manifest(folder: str | Path) -> dict[str, Any] | None:
    """The folder's manifest, or None when it has none or it cannot be read."""
    try:
        man = json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return man if isinstance(man, dict) else None


def intact_manifest(folder: str | Path) -> dict[str, Any]:
    """The folder's manifest when it is whole (it parses, and its own SHA-256 agrees);
    otherwise ManifestError naming manifest.json and what is wrong."""
    folder = Path(folder)
    path = folder / MANIFEST
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ManifestError(f"{path}: missing (nothing says what {folder} holds or whether "
                            "the work that wrote it finished)") from None
    except OSError as exc:
        raise ManifestError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ManifestError(f"{path}: damaged (not UTF-8 text)") from None
    try:
        man = json.loads(text)
    except ValueError as exc:
        raise ManifestError(f"{path}: damaged or truncated (not JSON: {exc})") from None
    if not isinstance(man, dict) or not isinstance(man.get("files"), list):
        raise ManifestError(f"{path}: damaged (not a manifest: no list of files)")
    if SELF_HASH in man and man[SELF_HASH] != _self_hash(man):
        raise ManifestError(f"{path}: damaged (its content differs from its own SHA-256, "
                            f"field {SELF_HASH})")
    return man


def check_folder(folder: str | Path, reads: list[str] | tuple[str, ...] = (), *,
                 statuses: tuple[str, ...] | None = ("complete",)) -> dict[str, Any]:
    """The folder's manifest, after checking that it is whole, that its status is one of
    `statuses` (None: any), that every file it lists is there with the listed size and
    SHA-256, and that it lists each of `reads` (the files the caller is about to read).
    Anything else is a ManifestError naming the file."""
    folder = Path(folder)
    man = intact_manifest(folder)
    status = man.get("status")
    if status not in STATUSES:
        raise ManifestError(f"{folder / MANIFEST}: damaged (status {status!r}; allowed: "
                            f"{', '.join(STATUSES)})")
    if statuses is not None and status not in statuses:
        why = f": {man['error']}" if man.get("error") else ""
        raise ManifestError(f"{folder / MANIFEST}: status {status!r} (the work that wrote "
                            f"{folder} did not finish{why})", unfinished=True)
    listed = {}
    for f in man["files"]:
        if not (isinstance(f, dict) and isinstance(f.get("path"), str)):
            raise ManifestError(f"{folder / MANIFEST}: damaged (a file entry {f!r})")
        listed[f["path"]] = f
    for name in reads:
        if name not in listed:
            raise ManifestError(f"{folder / name}: not listed in {folder / MANIFEST} (not "
                                "written by the work the manifest describes)")
    for f in listed.values():
        why = _entry_problem(folder, f)
        if why is not None:
            raise ManifestError(why)
    return man


def _entry_problem(folder: Path, f: dict[str, Any]) -> str | None:
    p = folder / f["path"]
    try:
        size = p.stat().st_size
    except OSError:
        return f"{p}: missing (listed in {folder / MANIFEST})"
    if size != f.get("size"):
        return (f"{p}: {size} bytes, {folder / MANIFEST} lists {f.get('size')} (truncated or "
                "changed since it was written)")
    if sha256_file(p) != f.get("sha256"):
        return (f"{p}: its SHA-256 differs from the one {folder / MANIFEST} lists (changed "
                "or damaged since it was written)")
    return None


def listed_file_problem(folder: str | Path, man: dict[str, Any], name: str) -> str | None:
    """Why the file `name` of `folder` does not agree with the (intact) manifest `man`: not
    listed, missing, another size or SHA-256; None when it agrees."""
    folder = Path(folder)
    entry = next((f for f in man.get("files", []) if isinstance(f, dict)
                  and f.get("path") == name), None)
    if entry is None:
        return (f"{folder / name}: not listed in {folder / MANIFEST} (not written by the work "
                "the manifest describes)")
    return _entry_problem(folder, entry)


def folder_problem(folder: str | Path, reads: list[str] | tuple[str, ...] = (), *,
                   statuses: tuple[str, ...] | None = ("complete",)) -> str | None:
    """Why `check_folder` refuses the folder, or None when it verifies."""
    try:
        check_folder(folder, reads, statuses=statuses)
    except ManifestError as exc:
        return str(exc)
    return None


def verify(folder: str | Path) -> bool:
    """True when the folder's manifest is whole, says `complete` and every file it lists is
    there with the listed size and SHA-256."""
    return folder_problem(folder) is None


def check_free_space(folder: str | Path, need: int, what: str) -> None:
    """Refuse early (OutputError) when the file system of `folder` has less than `need`
    bytes free; `what` says what needs them (shown in the message)."""
    probe = Path(folder)
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if free < need:
        raise OutputRefused(f"--out {folder}: {what} needs up to {need / 1e6:.1f} MB, only "
                          f"{free / 1e6:.1f} MB free on {probe}")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt so that the same clean-up runs."""

    signum = signal.SIGTERM


def interrupt_signal(exc: BaseException) -> int:
    """The signal number behind an interrupt (SIGINT unless the exception says otherwise)."""
    return int(getattr(exc, "signum", signal.SIGINT))


def interrupt_exit_code(exc: BaseException) -> int:
    """The shell's exit code for a command stopped by a signal: 128 + its number
    (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + interrupt_signal(exc)


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """While the block runs, SIGTERM raises `Terminated` (a KeyboardInterrupt) instead of
    killing the process, so output folders are finished and marked `interrupted`.
    Outside the main thread (no signal handlers there) the block runs unchanged."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def raise_terminated(signum: int, frame: Any) -> None:
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def is_empty_dir(path: Path) -> bool:
    """True when `path` is a folder with nothing in it."""
    return path.is_dir() and not any(path.iterdir())


def check_target(target: str | Path, mode: str = "new") -> Path:
    """Refuse early what cannot become the output folder `target`: a file, a non-empty
    folder without overwrite/resume, a parent that is not writable."""
    if mode not in MODES:
        raise ValueError(f"output mode {mode!r}; allowed: {', '.join(MODES)}")
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise OutputRefused(f"--out {target}: exists and is not a directory")
    if mode == "new" and target.exists() and not is_empty_dir(target):
        raise OutputExistsError(
            f"--out {target}: exists and is not empty; pass --overwrite to replace it "
            f"whole, or --resume to continue a study there")
    parent = target.parent if not target.exists() else target
    probe_dir = parent
    while not probe_dir.exists():
        probe_dir = probe_dir.parent
    if not os.access(probe_dir, os.W_OK | os.X_OK):
        raise OutputRefused(f"--out {target}: {probe_dir} is not writable")
    # Write access is not enough (root may write everywhere; /proc and /sys hold no
    # folders): a folder made and removed there proves that one can be.
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".soacosim-probe-", dir=probe_dir))
    except OSError as exc:
        raise OutputRefused(f"--out {target}: cannot create a folder in {probe_dir}: "
                            f"{exc.strerror or exc}") from None
    return target


def refuse_replacing_cwd(target: str | Path) -> None:
    """Refuse an output folder that is replaced whole (renamed away) when it is the current
    directory or holds it: the shell would be left in a removed folder."""
    here = Path.cwd().resolve()
    t = Path(target).resolve()
    if t == here or t in here.parents:
        raise OutputRefused(f"--out {target}: is the current directory or holds it, and the "
                            f"output folder is replaced whole; name a folder inside it, e.g. "
                            f"--out {Path(target) / 'results'}")


def remove_aside(path: Path) -> None:
    """Move `path` aside (a hidden name beside it) and remove it: a symlink is unlinked,
    never followed, so nothing outside it is touched and no `.NAME.old-PID` stays."""
    aside = path.with_name(f".{path.name}.old-{os.getpid()}")
    os.replace(path, aside)
    if aside.is_symlink():
        aside.unlink()
    else:
        shutil.rmtree(aside, ignore_errors=True)


class RunFolder:
    """The owner of one run's output folder: work happens in `tmp` (a fresh folder beside
    `target`), and `finish(status)` writes the manifest and renames `tmp` into place —
    replacing an old target whole when `overwrite` was asked for.

        with RunFolder("results/one", overwrite=False) as rf:
            ... write into rf.tmp ...
            rf.finish("complete")

    Leaving the block without `finish` (an exception, KeyboardInterrupt) finishes the folder
    as "failed" or "interrupted", so partial results are kept and marked, never mixed with
    an earlier run's files.
    """

    def __init__(self, target: str | Path, *, overwrite: bool = False,
                 command: str | None = None, fields: dict[str, Any] | None = None) -> None:
        self.target = check_target(target, "overwrite" if overwrite else "new")
        refuse_replacing_cwd(self.target)
        self.overwrite = overwrite
        self.command = command
        self.fields = dict(fields or {})  # more manifest fields (a study's run: its hash)
        self.started = now()
        self.tmp = _tmp_name(self.target)
        self.manifest: dict[str, Any] | None = None

    def __enter__(self) -> RunFolder:
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
            self.tmp.mkdir()
            write_manifest(self.tmp, status="running", started=self.started,
                           command=self.command)
        except OSError as exc:
            shutil.rmtree(self.tmp, ignore_errors=True)
            raise OutputRefused(f"--out {self.target}: cannot write there: "
                                f"{exc.strerror or exc}") from exc
        return self

    def finish(self, status: str, **extra: Any) -> dict[str, Any]:
        """Write the manifest with `status` and move the folder into place."""
        self.manifest = write_manifest(self.tmp, status=status, started=self.started,
                                       command=self.command, **{**self.fields, **extra})
        old = None
        if self.target.exists():
            if not (self.overwrite or is_empty_dir(self.target)):
                raise OutputExistsError(f"{self.target}: appeared while the run was going; "
                                        f"the run is kept in {self.tmp}")
            old = self.target.with_name(f".{self.target.name}.old-{os.getpid()}")
            os.replace(self.target, old)
        elif self.target.is_symlink():  # a dangling link is replaced by the folder
            old = self.target.with_name(f".{self.target.name}.old-{os.getpid()}")
            os.replace(self.target, old)
        os.replace(self.tmp, self.target)
        if old is not None and old.is_symlink():  # the link, not what it points to
            old.unlink()
        elif old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.manifest

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: Any) -> None:
        if self.manifest is not None or not self.tmp.exists():
            return
        status = "interrupted" if exc_type is not None and issubclass(
            exc_type, KeyboardInterrupt | SystemExit) else "failed"
        with contextlib.suppress(OSError):
            self.finish(status, error=None if exc is None else f"{exc_type.__name__}: {exc}")
