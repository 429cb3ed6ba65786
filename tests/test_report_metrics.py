"""The summary metrics are computed in one pass over the log, row group by row group, so a
run's peak memory does not grow with its length: on logs split into many row groups they
equal the whole-array computation (the oracle below: numpy on the whole signals of
Result.load, and the whole-array divergence test the module had before it streamed) -
bit for bit for maxima, minima, counts, last values and per-joint sums; within 1e-12
relative for the sums over all joints and samples, whose order of summation changed."""

from __future__ import annotations

import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.metrics import (
    INERTIAL_SIGNALS,
    OSCILLATION_HZ,
    PINNED_SHARE,
    V_FLOOR_RAD,
    V_GROWTH,
    V_WINDOW_S,
    Divergence,
    divergence,
    metrics,
)
from cosim.result import ParquetLog, Result
from cosim.runner import run_scenario
from cosim.scenario import build_diagram, load

# Fields a sum over all joints and samples gives: their summation order changed.
SUMMED = ("rms_error_rad", "rms_error_last_half_rad", "rms_error_settled_rad",
          "tip_rms_error_m")


def whole_divergence(times, err, est, lo, hi, settled_from):
    """The divergence test over whole arrays, as cosim/report/metrics.py computed it before
    it streamed (the oracle)."""
    why = []
    settled = times >= settled_from
    if est is not None and lo is not None and hi is not None and np.any(settled):
        e = est[settled][:, : lo.size]
        share = ((e <= lo * (1 + 1e-9)) | (e >= hi * (1 - 1e-9))).mean(axis=0)
        links = np.flatnonzero(share >= PINNED_SHARE)
        if links.size:
            why.append("estimates pinned at a bound: " + ", ".join(
                f"parameter {k} ({share[k]:.0%} of the settled window)" for k in links))
    e_set = err[settled]
    rms = float(np.sqrt(np.mean(e_set**2))) if e_set.size else 0.0
    if e_set.shape[0] >= 3 and rms > V_FLOOR_RAD:
        d2 = float(np.sqrt(np.mean(np.diff(e_set, 2, axis=0) ** 2)))
        f_eq = math.sqrt(d2 / rms) / (2.0 * math.pi * float(times[1] - times[0]))
        if f_eq > OSCILLATION_HZ:
            why.append(f"settled error oscillating at about {f_eq:.1f} Hz")
    windows = int((times[-1] - times[0]) // V_WINDOW_S) if times.size > 1 else 0
    if windows >= 3:
        V = np.array([np.mean(w**2) for w in np.array_split(err, windows)])
        for k in range(2, windows):
            before = float(np.min(V[1:k]))
            if V[k] > V_FLOOR_RAD**2 and V[k] > V_GROWTH * before:
                why.append(f"tracking error rising: mean square {V[k]:.3g} rad^2 in window "
                           f"{k + 1}/{windows}, {V[k] / before:.1f}x the smallest before")
                break
    return {"diverged": bool(why), "divergence_reason": "; ".join(why) or None}


def test_divergence_fed_in_chunks_equals_the_whole_array_test():
    """Each reason of the test (rising V, fast oscillation, pinned estimates), fed in
    uneven chunks whose edges fall inside windows and the settled window's start."""
    t = np.arange(0.0, 20.0, 1e-3)
    converging = 1e-2 * np.sin(2 * np.pi * 0.25 * t)[:, None] * np.exp(-t / 3.0)[:, None] \
        * np.ones((1, 6))
    burst = converging.copy()
    burst[14000:15000] += 1e-2 * np.sin(2 * np.pi * 0.3 * t[14000:15000])[:, None]
    chatter = converging + 1e-3 * np.sin(2 * np.pi * 40.0 * t)[:, None]
    lo, hi = np.full(6, 0.1), np.full(6, 10.0)
    est = np.ones((t.size, 6))
    est[12000:, 5] = 0.1
    cases = [(burst, None, None, None), (chatter, None, None, None),
             (converging, est, lo, hi), (burst + chatter - converging, est, lo, hi)]
    edges = [0, 1, 2, 3, 4999, 5001, 9999, 10000, 10001, 10002, 13333, t.size]
    for err, e, a, b in cases:
        want = whole_divergence(t, err, e, a, b, 10.0)
        assert want["diverged"]
        assert divergence(t, err, e, a, b, 10.0) == want
        test = Divergence(t, a, b, 10.0)
        for r0, r1 in zip(edges[:-1], edges[1:], strict=True):
            test.add(t[r0:r1], err[r0:r1], None if e is None else e[r0:r1])
        assert test.result() == want


def _split(res: Result, path, rows: int) -> Result:
    """The log of `res` rewritten in row groups of `rows` samples."""
    sink = ParquetLog(path, chunk_rows=rows)
    sink.open(res.column_names())
    for chunk in res.chunks(rows):
        sink.write(chunk[:, 0], chunk[:, 1:])
    out = sink.close()
    assert pq.ParquetFile(path).num_row_groups == -(-res.time.size // rows) > 3
    return out


def _oracle(sc, res, ctx, settled_from):
    """The record's fields from numpy on the whole signals."""
    err = res["traj.q_d"] - res["plant.q"]
    settled = res.time >= settled_from
    want = {"rms_error_rad": np.sqrt(np.mean(err**2)), "max_error_rad": np.max(np.abs(err)),
            "rms_error_last_half_rad": np.sqrt(np.mean(err[err.shape[0] // 2:] ** 2)),
            "rms_error_settled_rad": np.sqrt(np.mean(err[settled] ** 2)),
            "rms_error_per_joint_rad": np.sqrt(np.mean(err**2, axis=0)).tolist(),
            "saturation_ratio": float(np.mean(np.any(res["limit.saturated"] > 0.5, axis=1)))
            if "limit.saturated" in res else 0.0}
    robot = ctx["robot"]
    if sc.data["study"] == "operational":
        d = robot.tip_positions(res["traj.q_d"]) - robot.tip_positions(res["plant.q"])
        want["tip_rms_error_m"] = np.sqrt(np.mean(np.sum(d**2, axis=1)))
    est_key = next((k for k in ("actc.m_hat", "slotine.m_hat") if k in res), None)
    est = res[est_key] if est_key else None
    if est is not None:
        want["estimate_ratio"] = (est[-1] / ctx["plant"].mass_parameters[:est.shape[1]]
                                  ).tolist()
    lo, hi = ctx.get("estimate_bounds") or (None, None)
    want.update(whole_divergence(res.time, err, est, lo, hi, settled_from))
    qd, q = np.abs(res["plant.qd"]), res["plant.q"]
    lower, upper = robot.joint_limits.position.T
    want["speed_ratio_per_joint"] = (np.nanmax(qd, axis=0) / robot.joint_limits.velocity
                                     ).tolist()
    want["position_excess_rad"] = np.maximum(np.nanmax(q - upper, axis=0), np.nanmax(
        lower - q, axis=0)).clip(min=0.0).tolist()
    if "actc.pi_hat" in res:
        from controllers import pseudo_inertia

        want["payload_consistent"] = min(float(np.linalg.eigvalsh(pseudo_inertia(p))[0])
                                         for p in res["actc.pi_hat"]) > 0
        want["payload_mass_estimate"] = float(res["actc.pi_hat"][-1, 0])
    key = next((k for k in INERTIAL_SIGNALS if k in res), None)
    if key is not None:
        from controllers.inertial import min_eigenvalues

        want["inertial_min_eigenvalue"] = float(np.min(min_eigenvalues(res[key].reshape(-1))))
    return want


# (scenario, changes): a diverging adaptive run of 20 s (estimates with bounds, four V
# windows, torque limits), the flange path, the payload and the inertial estimates.
RUNS = [("joint_actc-scaled_x2", {"controller": {"gamma": 20.0}}),
        ("ellipse_ctc_x1.5", {"master": {"duration": 2.0}}),
        ("payload_payload-adaptive", {"master": {"duration": 1.0}}),
        ("joint_actc-inertial_x1.5", {"master": {"duration": 1.0}})]


@pytest.mark.filterwarnings("ignore:.*above the stable gain")
@pytest.mark.parametrize(("name", "changes"), RUNS, ids=[n for n, _ in RUNS])
def test_streamed_metrics_equal_the_whole_signal_computation(name, changes, tmp_path):
    sc = load(name).with_changes(**changes)
    _, rec = run_scenario(sc, tmp_path / "run", progress=False)
    res = _split(Result.load(tmp_path / "run"), tmp_path / "split.parquet",
                 rows=1000 if sc["master"]["duration"] > 5 else 150)
    d, ctx = build_diagram(sc)
    d.blocks["plant"].close()
    got = metrics(sc, res, ctx)
    # the same record from the one-row-group log the run wrote, in the same field order
    assert list(got) == [k for k in rec if k != "wall_time_s"]
    for k, v in got.items():
        if k in SUMMED and v is not None:
            assert v == pytest.approx(rec[k], rel=1e-12, abs=0), k
        else:
            assert v == rec[k], k
    want = _oracle(sc, res, ctx, got["settled_from_s"])
    for k, v in want.items():
        if k in SUMMED:
            assert got[k] == pytest.approx(float(v), rel=1e-12, abs=0), k
        else:  # maxima, minima, counts, last values, per-joint sums: the same bits
            assert got[k] == v, (k, got[k], v)
    if name == "joint_actc-scaled_x2":
        assert got["diverged"] and res.time.size > 20 * 1000
    # the figures' decimated signals, read row group by row group: the same samples
    n = res.time.size
    fig = res.decimated(n // 7)
    idx = np.unique(np.r_[np.arange(0, n, -(-n // (n // 7))), n - 1])
    assert idx.size < n // 6
    assert np.array_equal(fig.time, res.time[idx])
    assert np.array_equal(fig["plant.q"], res["plant.q"][idx])


def test_metrics_memory_does_not_grow_with_the_log(tmp_path):
    """metrics() of a 400 s log (400 001 samples of 6-joint signals, 20 MB per signal) in
    Parquet row groups of CHUNK_ROWS holds well under one signal's size at its peak: what a
    whole-signal computation holds (the error, its square, both joint signals) is 4-6x it."""
    import tracemalloc

    from cosim.result import CHUNK_ROWS

    sc = load("joint_actc-scaled_x2").with_changes(master={"duration": 2.0})
    short, _ = run_scenario(sc, progress=False)
    names = short.column_names()
    n = 400_001
    sink = ParquetLog(tmp_path / "long.parquet")
    sink.open(names)
    base = np.hstack([short.time[:, None], *(short[k] for k in short.signals)])[:-1]
    for r0 in range(0, n, CHUNK_ROWS):
        rows = np.arange(r0, min(r0 + CHUNK_ROWS, n))
        block = base[rows % base.shape[0]].copy()
        block[:, 0] = rows * 1e-3
        sink.write(block[:, 0], block[:, 1:])
    long = sink.close()
    d, ctx = build_diagram(sc)
    d.blocks["plant"].close()
    tracemalloc.start()
    rec = metrics(sc.with_changes(master={"duration": 400.0}), long, ctx)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    one_signal = n * 6 * 8
    assert rec["rms_error_rad"] > 0 and peak < 0.5 * one_signal, (peak, one_signal)


def test_blocks_of_an_in_memory_result_and_a_missing_signal():
    t = np.arange(10.0)
    res = Result(t, {"a.x": np.arange(20.0).reshape(10, 2)})
    got = list(res.blocks(["a.x"], rows=4))
    assert [len(tt) for tt, _ in got] == [4, 4, 2]
    assert np.array_equal(np.vstack([b["a.x"] for _, b in got]), res["a.x"])
    with pytest.raises(KeyError, match="no signal 'b.y'; signals: a.x"):
        next(res.blocks(["b.y"]))
