"""How a Result shows in a notebook (`Result._repr_html_`): a summary table (duration,
step, samples, engine, every signal with its width) and, when the log holds a joint
position and its reference, the tracking error q_d - q per joint as an inline PNG.

Cheap for long runs: the figure is drawn from at most `FIGURE_SAMPLES` samples (the
logged values at evenly spaced indices, Result.decimated), and the table reads only the
time column and the signal widths (a Parquet-backed result reads no signal for it).
"""

from __future__ import annotations

import base64
import html
import io
from typing import Any

import numpy as np

# `result` is a cosim.results.result.Result (not imported: that module imports this one).
Result = Any

FIGURE_SAMPLES = 2000  # a figure 6 inches wide has fewer pixels than that
TABLE_CLASS = "soacosim-result"  # the summary table's class, for tests and styling
# The signal names a scenario run logs (cosim.scenario.build): the plant's joint position
# and the trajectory's reference.
Q_SIGNAL, Q_DESIRED_SIGNAL = "plant.q", "traj.q_d"


def tracking_signals(result: Result) -> tuple[str, str] | None:
    """(q, q_d): `plant.q` and `traj.q_d` when logged, else the one signal named `*.q`
    and the one named `*.q_d` of the same width; None when the log has no such pair."""
    if Q_SIGNAL in result and Q_DESIRED_SIGNAL in result:
        return Q_SIGNAL, Q_DESIRED_SIGNAL
    widths = result.widths()
    q = [k for k in widths if k.endswith(".q")]
    q_d = [k for k in widths if k.endswith(".q_d")]
    if len(q) == 1 and len(q_d) == 1 and widths[q[0]] == widths[q_d[0]]:
        return q[0], q_d[0]
    return None


def tracking_png(result: Result, max_samples: int = FIGURE_SAMPLES) -> bytes | None:
    """The tracking error q_d - q per joint over time as PNG bytes (None without q and
    q_d, or with fewer than two samples). Drawn on a matplotlib Figure of its own (no
    pyplot: nothing global changes, nothing opens a window)."""
    names = tracking_signals(result)
    if names is None or result.time.size < 2:
        return None
    from matplotlib.figure import Figure

    small = result.decimated(max_samples)
    err = small[names[1]] - small[names[0]]
    fig = Figure(figsize=(6.0, 2.6), dpi=80)
    ax = fig.add_subplot()
    for j in range(err.shape[1]):
        ax.plot(small.time, err[:, j], lw=0.9, label=f"{j + 1}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"{names[1]} − {names[0]}")
    ax.set_title("tracking error per joint", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(title="joint", fontsize=7, title_fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _step(time: np.ndarray, metadata: dict) -> float | None:
    master = (metadata.get("scenario") or {}).get("master") or {}
    if isinstance(master.get("step"), int | float):
        return float(master["step"])
    return float(time[1] - time[0]) if time.size >= 2 else None


def summary_html(result: Result, *, figure: bool = True) -> str:
    """The notebook view of `result`: the summary table, then the tracking figure."""
    t = result.time
    duration = float(t[-1] - t[0]) if t.size else 0.0
    step = _step(t, result.metadata)
    rows = [("duration", f"{duration:.6g} s"),
            ("step", "–" if step is None else f"{step:.6g} s"),
            ("samples", f"{t.size}"),
            ("engine", result.engine)]
    name = (result.metadata.get("scenario") or {}).get("name")
    if name:
        rows.insert(0, ("scenario", str(name)))
    if result.error:
        rows.append(("error", result.error))
    cells = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
                    f"<td style='text-align:left'>{html.escape(v)}</td></tr>" for k, v in rows)
    signals = "".join(f"<tr><td style='text-align:left'><code>{html.escape(k)}</code></td>"
                      f"<td>{w}</td></tr>" for k, w in result.widths().items())
    out = [f"<div class='{TABLE_CLASS}'><table class='{TABLE_CLASS}'>"
           "<thead><tr><th colspan='2' style='text-align:left'>soacosim Result</th></tr>"
           f"</thead><tbody>{cells}</tbody></table>",
           "<table><thead><tr><th style='text-align:left'>signal</th><th>width</th></tr>"
           f"</thead><tbody>{signals}</tbody></table>"]
    png = tracking_png(result) if figure else None
    if png is not None:
        out.append("<img alt='tracking error per joint' src='data:image/png;base64,"
                   f"{base64.b64encode(png).decode('ascii')}'/>")
    out.append("</div>")
    return "".join(out)
