"""The log of one FMU instance, kept so that a failing call can say why.

fmpy's default logger prints an FMU's messages and forgets them; the exception a failing
call raises then only says `fmi2Terminate failed with status 3`. `InstanceLog` is the
logger callback of one instance (FMI 2.0 or 3.0): it keeps the error, fatal and discard
messages for the error to quote (`reason`), and prints the others as fmpy would. The paths
of the FMU's temporary unpacked folder in a message are replaced by the FMU's own file
name, which is what the user knows.

    log = InstanceLog("plant", unzipdir, "arm.fmu")
    slave.instantiate(callbacks=log.fmi2_callbacks())      # FMI 2.0
    slave.instantiate(logMessage=log.fmi3_callback())      # FMI 3.0
    ...
    except Exception: raise SomeError(log.explain("fmi2Instantiate"))
"""

from __future__ import annotations

import logging
import os
from typing import Any

log = logging.getLogger(__name__)

LEVELS = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")
DISCARD = 2  # fmi2Discard / fmi3Discard: the first status whose message is a reason


class InstanceLog:
    """The messages of one FMU instance named `name`, unpacked in `unzipdir` from the file
    `label` (shown instead of the folder). `echo`: print the OK and warning messages (as
    fmpy's default logger does)."""

    def __init__(self, name: str, unzipdir: str | os.PathLike[str] | None = None,
                 label: str | os.PathLike[str] | None = None, *, echo: bool = True) -> None:
        self.name = name
        self.unzipdir = os.fspath(unzipdir) if unzipdir is not None else None
        self.label = os.fspath(label) if label is not None else None
        self.echo = echo
        self.reasons: list[str] = []  # discard, error and fatal messages since clear()
        self.messages: list[tuple[str, str, str]] = []  # (level, category, text), all
        self._callbacks: Any = None

    def readable(self, text: str) -> str:
        """`text` with the unpacked folder's paths shown as the FMU file's."""
        if self.unzipdir and self.label:
            for d in {self.unzipdir, os.path.realpath(self.unzipdir)}:
                text = text.replace(d.rstrip("/\\") + os.sep, f"{self.label}: ")
                text = text.replace(d.rstrip("/\\") + "/", f"{self.label}: ")
        return text

    def record(self, status: int, category: bytes | None, message: bytes | None) -> None:
        level = LEVELS[status] if 0 <= status < len(LEVELS) else str(status)
        text = self.readable((message or b"").decode("utf-8", "replace"))
        self.messages.append((level, (category or b"").decode("utf-8", "replace"), text))
        if status >= DISCARD:
            self.reasons.append(text)
        elif self.echo:  # the FMU's notes (a limit left, a step clamped) through logging
            log.log(logging.WARNING if level == "WARNING" else logging.INFO, "[%s] %s", level,
                    text)

    def fmi2_callbacks(self) -> Any:
        """fmi2CallbackFunctions with this logger (kept alive by this object). The FMU
        passes each message as a format without arguments ('%' escaped as '%%',
        fmu/cpp/fmi2.cpp), so the variadic logger needs no proxy."""
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        def log(env: Any, name: bytes, status: int, category: bytes, message: bytes) -> None:
            self.record(status, category, (message or b"").replace(b"%%", b"%"))

        logger = fmi2CallbackLoggerTYPE(log)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = logger
        self._callbacks = (logger, callbacks)
        return callbacks

    def fmi3_callback(self) -> Any:
        """The FMI 3.0 logMessage callable (fmpy wraps and keeps it)."""
        return lambda env, status, category, message: self.record(status, category, message)

    def clear(self) -> None:
        self.reasons.clear()

    def explain(self, call: str, fallback: str = "") -> str:
        """One line: `name: call failed: what the FMU said` (its discard/error messages
        since the last clear, joined), or the fallback when it said nothing."""
        lines = (line.strip() for r in self.reasons for line in r.splitlines())
        said = "; ".join(dict.fromkeys(line for line in lines if line))
        prefix = f"{self.name}: "
        if said.startswith(prefix):  # FMI 3.0 messages carry the instance name already
            said = said[len(prefix):]
        base = call.split("(")[0]  # "fmi2SetReal(tau)": the call and the port it set
        if said.startswith(base + ": "):
            said = said[len(base) + 2:]
        return f"{self.name}: {call} failed: {said or fallback or 'the FMU logged no reason'}"


__all__ = ["InstanceLog"]
