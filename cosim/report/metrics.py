"""The summary record of a run: what a user judges a run by (docs/results.md).

Besides the whole-run error, the record carries the *settled* error (by default over the
last half of the run): the whole-run RMS of an adaptive controller is dominated by its
first seconds of adaptation, the settled figure is what it converges to. It
also carries the per-link estimate ratios and a divergence flag (see `divergence`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ..results.result import Result

if TYPE_CHECKING:  # a type only: the figures and the animation import this module
    from ..scenario import Scenario

# Estimate blocks whose `m_hat` output the metrics read, in the diagram's names.
ESTIMATE_SIGNALS = ("actc.m_hat", "slotine.m_hat")
# The joint torque the plant received, in the diagram's names: the plant's own record where
# the log has it, else the output of the last block before the plant.
TORQUE_SIGNALS = ("plant.tau_applied", "limit.tau", "inner.tau", "actc.tau", "slotine.tau",
                  "pd.tau")

# Divergence test (docs/references.md §3, "stability of the sampled update"): a run has
# diverged when an estimate sits on a bound of its projection for at least PINNED_SHARE of
# the settled window, or when the tracking error's Lyapunov term rises: over windows of
# V_WINDOW_S (no shorter than the trajectories' periods, 4-5 s, so that V of a periodic
# error is flat), the mean square error of a window exceeds V_GROWTH times the smallest of
# the windows before it (the first, the start-up transient, left out) and the floor
# below, so that numerical noise about an exact model never counts. An unstable sampled
# update shows as bursts of growing error where the frozen loop is unstable; a converging
# or periodic run keeps V falling or flat (measured ratios <= 3.3 just below the bound).
PINNED_SHARE = 0.05
V_WINDOW_S = 5.0
V_GROWTH = 4.0
V_FLOOR_RAD = 2e-4
# ... or when the settled error oscillates fast: its equivalent frequency
# sqrt(rms(second difference) / rms) / (2 pi dt) above this, while the trajectories move at
# 0.2-0.25 Hz (measured: 0.3-1.1 Hz for every stable run, 3.6-4.2 Hz once the gain is
# above the sampled-update bound).
OSCILLATION_HZ = 2.0


def flange_paths(robot: Any, res: Result) -> tuple[np.ndarray, np.ndarray]:
    """Desired and actual flange positions from the logged joint signals (the same
    kinematics as the FMU's p_tip output)."""
    return robot.tip_positions(res["traj.q_d"]), robot.tip_positions(res["plant.q"])


def torque_signal(res: Result) -> str | None:
    """The logged signal of the torque the plant received (see TORQUE_SIGNALS); None when
    the log has none."""
    return next((name for name in TORQUE_SIGNALS if name in res), None)


def record_controller(record: dict[str, Any]) -> str:
    """The controller a summary record is shown under. Records name the scaled gradient law
    "actc-scaled" themselves; older records said "actc" with gamma_mode "scaled"
    (Slotine-Li's scaled gain is no other label)."""
    scaled = record["controller"] == "actc" and record.get("gamma_mode") == "scaled"
    return "actc-scaled" if scaled else record["controller"]


def controller_label(controller: dict[str, Any]) -> str:
    """The record's `controller`: "ctc", "actc" (the thesis's Gamma = 500 I),
    "actc-recommended" (the default adaptive setting, composite least squares),
    "actc-scaled" (the per-link gradient gain Gamma_i = gamma m_i^2), "slotine-li", "pd";
    with estimate = "inertial" (ten parameters per link): "actc-inertial" (composite),
    "actc-thesis-inertial", "actc-scaled-inertial", "slotine-li-inertial"."""
    kind = controller["type"]
    if kind == "actc":
        if controller["estimate"] == "payload":
            return "payload-adaptive"
        if controller["estimate"] == "inertial":
            if controller["adaptation"] == "composite":
                return "actc-inertial"
            return f"actc-{controller['gamma_mode']}-inertial"
        if controller["adaptation"] == "composite":
            return "actc-recommended"
        return {"thesis": "actc", "scaled": "actc-scaled"}[controller["gamma_mode"]]
    if kind == "slotine" and controller["estimate"] == "inertial":
        return "slotine-li-inertial"
    return {"slotine": "slotine-li"}.get(kind, kind)


def _sequential_sum(acc: np.ndarray | None, rows: np.ndarray) -> np.ndarray:
    """acc + rows[0] + rows[1] + ..., row by row: the order numpy sums an (N, w) array over
    axis 0 in, so that a sum fed chunk by chunk has the very bits of the whole array's."""
    if acc is None:
        return np.add.reduce(rows, axis=0)
    return np.add.reduce(np.vstack([acc[None], rows]), axis=0)


class Divergence:
    """The divergence test (see `divergence`) fed the tracking error chunk by chunk, in time
    order: what it holds does not grow with the run. `times` are the whole run's sample
    times (they fix the settled window and the V windows)."""

    def __init__(self, times: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None,
                 settled_from: float) -> None:
        self.times, self.lo, self.hi, self.settled_from = times, lo, hi, settled_from
        n = times.size
        self.windows = int((times[-1] - times[0]) // V_WINDOW_S) if n > 1 else 0
        if self.windows >= 3:  # np.array_split's pieces: the first n % windows one longer
            q, r = divmod(n, self.windows)
            self.edges = np.cumsum([0] + [q + 1] * r + [q] * (self.windows - r))
            self.window_sq = np.zeros(self.windows)
        self.row = 0
        # Sums of squares: chunk sums (numpy's pairwise sum inside a chunk) added in order.
        self.settled_sq, self.settled_n = 0.0, 0
        self.d2_sq, self.d2_n = 0.0, 0
        self.tail: np.ndarray | None = None  # the last two settled error rows seen
        self.pinned: np.ndarray | None = None
        self.settled_rows = 0
        self.width = 1

    def add(self, t: np.ndarray, err: np.ndarray, est: np.ndarray | None,
            err2: np.ndarray | None = None) -> None:
        """The next rows: their times, tracking errors and (or None) estimates."""
        e2 = err**2 if err2 is None else err2
        settled = t >= self.settled_from
        e_set = err[settled]
        if e_set.shape[0]:
            self.settled_sq += float(np.sum(e2[settled]))
            self.settled_n += e_set.size
            self.settled_rows += e_set.shape[0]
            run = e_set if self.tail is None else np.vstack([self.tail, e_set])
            if run.shape[0] >= 3:
                self.d2_sq += float(np.sum(np.diff(run, 2, axis=0) ** 2))
                self.d2_n += (run.shape[0] - 2) * run.shape[1]
            self.tail = run[-2:]
            if est is not None and self.lo is not None and self.hi is not None:
                e = est[settled][:, : self.lo.size]
                hit = ((e <= self.lo * (1 + 1e-9)) | (e >= self.hi * (1 - 1e-9))).sum(axis=0)
                self.pinned = hit if self.pinned is None else self.pinned + hit
        self.width = err.shape[1]
        if self.windows >= 3:  # the windows this chunk overlaps, each its own sum
            r0, r1 = self.row, self.row + err.shape[0]
            for k in range(int(np.searchsorted(self.edges, r0, side="right")) - 1,
                           int(np.searchsorted(self.edges, r1, side="left"))):
                a, b = max(self.edges[k], r0) - r0, min(self.edges[k + 1], r1) - r0
                self.window_sq[k] += float(np.sum(e2[a:b]))
        self.row += err.shape[0]

    def settled_rms(self) -> float:
        return math.sqrt(self.settled_sq / self.settled_n) if self.settled_n else 0.0

    def result(self) -> dict[str, Any]:
        """{"diverged", "divergence_reason"} once every row has been added."""
        why: list[str] = []
        if self.pinned is not None and self.settled_rows:
            share = self.pinned / self.settled_rows
            links = np.flatnonzero(share >= PINNED_SHARE)
            if links.size:
                why.append("estimates pinned at a bound: " + ", ".join(
                    f"parameter {k} ({share[k]:.0%} of the settled window)" for k in links))
        rms = self.settled_rms()
        if self.settled_rows >= 3 and rms > V_FLOOR_RAD:
            dt = float(self.times[1] - self.times[0])
            d2 = math.sqrt(self.d2_sq / self.d2_n)
            f_eq = math.sqrt(d2 / rms) / (2.0 * math.pi * dt)
            if f_eq > OSCILLATION_HZ:
                why.append(f"settled error oscillating at about {f_eq:.1f} Hz")
        if self.windows >= 3:
            V = self.window_sq / (np.diff(self.edges) * self.width)
            for k in range(2, self.windows):
                before = float(np.min(V[1:k]))
                if V[k] > V_FLOOR_RAD**2 and V[k] > V_GROWTH * before:
                    why.append(f"tracking error rising: mean square {V[k]:.3g} rad^2 in "
                               f"window {k + 1}/{self.windows}, {V[k] / before:.1f}x the "
                               f"smallest before")
                    break
        return {"diverged": bool(why), "divergence_reason": "; ".join(why) or None}


def divergence(times: np.ndarray, err: np.ndarray, est: np.ndarray | None,
               lo: np.ndarray | None, hi: np.ndarray | None, settled_from: float
               ) -> dict[str, Any]:
    """Whether a run diverged, and why: estimates pinned at their projection bounds over
    the settled window, the tracking error's V (the mean square joint error of a window,
    psi^T P psi of eq. 5.10 up to its constant weights) rising window over window (runs of
    at least 3 windows), or the settled error oscillating fast. Whole arrays; `metrics`
    feeds a `Divergence` the log chunk by chunk instead."""
    test = Divergence(np.asarray(times, dtype=float), lo, hi, settled_from)
    test.add(test.times, err, est)
    return test.result()


INERTIAL_SIGNALS = ("actc.inertial_hat", "slotine.inertial_hat")


def inertial_metrics(pi_hat: np.ndarray) -> dict[str, Any]:
    """estimate = "inertial": the smallest eigenvalue of any link's pseudo-inertia over every
    logged step (`pi_hat`: those steps, or a part of them), and whether all were physically
    consistent (> 0)."""
    from controllers.inertial import min_eigenvalues

    least = float(np.min(min_eigenvalues(np.asarray(pi_hat).reshape(-1))))
    return {"inertial_min_eigenvalue": least, "inertial_consistent": least > 0.0}


def _least_inertial_eigenvalue(pi_hat: np.ndarray) -> float:
    return inertial_metrics(pi_hat)["inertial_min_eigenvalue"]


def _least_payload_eigenvalue(pi_hat: np.ndarray) -> float:
    """The smallest eigenvalue of the payload's pseudo-inertia over the rows of `pi_hat`
    (NaN when one is: a NaN estimate is not consistent)."""
    from controllers import pseudo_inertia

    return float(np.min([np.linalg.eigvalsh(pseudo_inertia(p))[0] for p in pi_hat]))


def payload_metrics(ctx: dict[str, Any], pi_hat: np.ndarray, least: float | None = None
                    ) -> dict[str, Any]:
    """The payload estimate at the end (mass, CoM in flange axes; the last row of `pi_hat`)
    against the plant's, and whether every logged estimate was physically consistent
    (pseudo-inertia > 0): `least` is the smallest eigenvalue over the log when a pass over
    it found it already, else it is computed from the rows of `pi_hat`."""
    pay = ctx["plant"].payload
    R_tip, p_tip = ctx["model"].tip_frame
    last = pi_hat[-1]
    mass = float(last[0])
    com = R_tip.T @ (last[1:4] / mass - p_tip) if mass > 0 else np.full(3, np.nan)
    if least is None:
        least = _least_payload_eigenvalue(pi_hat)
    return {
        "payload_mass_estimate": mass,
        "payload_com_estimate_m": com.tolist(),
        "payload_mass_error": abs(mass - pay.mass) / pay.mass if pay.mass > 0 else None,
        "payload_com_error_m": float(np.linalg.norm(com - pay.com)),
        "payload_consistent": least > 0.0,
    }


def joint_limit_metrics(robot: Any, res: Result) -> dict[str, Any]:
    """How close the plant came to its datasheet's joint limits (nothing lost, nothing
    silent: a run that leaves the robot's speed or range is flagged, not averaged in).

    `speed_ratio_per_joint`: max over the run of |q̇_i| / q̇_max,i (None for a joint without a
    speed limit); `position_excess_rad`: how far q_i went outside [lower, upper] (0 inside).
    One pass over the log (maxima: the same bits as over whole arrays)."""
    limits = robot.joint_limits
    vmax = np.asarray(limits.velocity, dtype=float)
    lower, upper = np.asarray(limits.position, dtype=float).T
    fastest, above, below = (np.full(vmax.shape, np.nan) for _ in range(3))
    for _, b in res.blocks(["plant.q", "plant.qd"]):
        q = np.asarray(b["plant.q"], dtype=float)
        # fmax ignores NaN as nanmax does (a column of NaN only stays NaN)
        fastest = np.fmax(fastest, np.fmax.reduce(np.abs(b["plant.qd"]), axis=0))
        above = np.fmax(above, np.fmax.reduce(q - upper, axis=0))
        below = np.fmax(below, np.fmax.reduce(lower - q, axis=0))
    finite = np.isfinite(vmax) & (vmax > 0)
    ratio = np.full(vmax.shape, np.nan)
    ratio[finite] = fastest[finite] / vmax[finite]
    excess = np.maximum(above, below).clip(min=0.0)
    return {
        "speed_ratio_per_joint": [None if np.isnan(r) else float(r) for r in ratio],
        "speed_limit_exceeded": bool(np.any(ratio[finite] > 1.0)),
        "position_excess_rad": [float(x) for x in excess],
        "position_limit_exceeded": bool(np.any(excess > 0.0)),
    }


class _ErrorPass:
    """One pass over a run's log for `metrics`, row group by row group: the tracking
    error's sums of squares and maximum, the saturated samples, the flange error, the last
    and extreme estimates, and the divergence test. Sums over all joints and samples are
    per-chunk sums (numpy's pairwise order inside a chunk) added in time order: within
    1e-12 relative of the whole-array sum (summation order only); per-joint sums, maxima,
    minima, counts and last values are the same bits as over whole arrays."""

    def __init__(self, res: Result, div: Divergence, keys: dict[str, str | None],
                 robot: Any | None) -> None:
        self.res, self.div, self.keys, self.robot = res, div, keys, robot
        self.half = res.time.size // 2
        self.sq = self.sq_half = self.tip_sq = 0.0
        self.n = self.n_half = self.saturated = 0
        self.max_abs = -np.inf
        self.per_joint: np.ndarray | None = None
        self.last: dict[str, np.ndarray] = {}
        self.least: dict[str, float] = {}

    def run(self) -> _ErrorPass:
        names = ["traj.q_d", "plant.q", *(k for k in self.keys.values() if k)]
        row = 0
        for t, b in self.res.blocks(dict.fromkeys(names)):
            err = b["traj.q_d"] - b["plant.q"]
            if not err.shape[0]:
                continue
            e2 = err**2
            self.sq += float(np.sum(e2))
            self.n += e2.size
            # np.maximum, not max(): a NaN error stays NaN, as np.max over the whole log
            self.max_abs = float(np.maximum(self.max_abs, np.max(np.abs(err))))
            late = slice(max(self.half - row, 0), None)
            self.sq_half += float(np.sum(e2[late]))
            self.n_half += e2[late].size
            self.per_joint = _sequential_sum(self.per_joint, e2)
            if self.robot is not None:
                d = self.robot.tip_positions(b["traj.q_d"]) - self.robot.tip_positions(
                    b["plant.q"])
                self.tip_sq += float(np.sum(np.sum(d**2, axis=1)))
            self._extras(b)
            est = b[self.keys["estimate"]] if self.keys["estimate"] else None
            self.div.add(t, err, est, e2)
            row += err.shape[0]
        return self

    def _extras(self, b: dict[str, np.ndarray]) -> None:
        if self.keys["saturated"]:
            self.saturated += int(np.count_nonzero(np.any(b[self.keys["saturated"]] > 0.5,
                                                          axis=1)))
        for what in ("estimate", "payload", "inertial"):
            key = self.keys[what]
            if key and b[key].shape[0]:
                self.last[what] = b[key][-1].copy()
        for what, least in (("payload", _least_payload_eigenvalue),
                            ("inertial", _least_inertial_eigenvalue)):
            key = self.keys[what]
            if key and b[key].shape[0]:
                self.least[what] = float(np.minimum(self.least.get(what, np.inf),
                                                    least(b[key])))


def metrics(sc: Scenario, res: Result, ctx: dict[str, Any], *,
            settled_from: float | None = None) -> dict[str, Any]:
    """The summary record of a run (fields of summary.json, see docs/results.md), from one
    pass over its log (a Parquet log read one row group at a time: memory does not grow
    with the run's length).

    `settled_from` [s] starts the settled window (default: half the logged duration)."""
    times = np.asarray(res.time, dtype=float)
    t_start, t_end = float(times[0]), float(times[-1])
    if settled_from is None:
        settled_from = t_start + 0.5 * (t_end - t_start)
    if not t_start <= settled_from < t_end:
        raise ValueError(f"metrics: settled_from = {settled_from} s must lie in the run "
                         f"[{t_start}, {t_end}) s")
    ctrl = sc["controller"]
    bounds = ctx.get("estimate_bounds")
    lo, hi = (bounds if bounds is not None else (None, None))
    keys = {"saturated": "limit.saturated" if "limit.saturated" in res else None,
            "estimate": next((k for k in ESTIMATE_SIGNALS if k in res), None),
            "payload": "actc.pi_hat" if "actc.pi_hat" in res else None,
            "inertial": next((k for k in INERTIAL_SIGNALS if k in res), None)}
    scan = _ErrorPass(res, Divergence(times, lo, hi, settled_from), keys,
                      ctx["robot"] if sc.data["study"] == "operational" else None).run()
    assert scan.per_joint is not None
    rows = times.size
    rec: dict[str, Any] = {
        "scenario": sc.name,
        "study": sc.data["study"],
        "mass_factor": ctrl["mass_factor"],
        "controller": controller_label(ctrl),
        "gamma_mode": ctrl["gamma_mode"] if ctrl["type"] in ("actc", "slotine") else None,
        # RMS over all joints and samples; max over both.
        "rms_error_rad": math.sqrt(scan.sq / scan.n),
        "max_error_rad": scan.max_abs,
        "rms_error_last_half_rad": math.sqrt(scan.sq_half / scan.n_half),
        "rms_error_settled_rad": scan.div.settled_rms(),
        "settled_from_s": float(settled_from),
        # Over the whole run, one value per joint.
        "rms_error_per_joint_rad": np.sqrt(scan.per_joint / rows).tolist(),
        "tip_rms_error_m": None,
        # Share of samples in which at least one joint sits on its torque limit.
        "saturation_ratio": scan.saturated / rows if keys["saturated"] else 0.0,
    }
    if scan.robot is not None:
        rec["tip_rms_error_m"] = math.sqrt(scan.tip_sq / rows)
    true = ctx["plant"].mass_parameters
    est = scan.last.get("estimate")
    n_links = ctx["plant"].dof
    final = est[:n_links] if est is not None else ctx["model"].masses
    true_links = true[:n_links]
    # Relative error of the controller's link masses at the end of the run (mass-weighted).
    rec["final_mass_error"] = float(np.linalg.norm(final - true_links)
                                    / np.linalg.norm(true_links))
    rec["final_masses"] = final.tolist()
    # Per link: estimate / true at the end (1 = converged), links then payload if adapted.
    last = est if est is not None else ctx["model"].mass_parameters[:n_links]
    rec["estimate_ratio"] = (last / true[: last.size]).tolist()
    if "payload" in scan.last:
        rec.update(payload_metrics(ctx, scan.last["payload"][None], scan.least["payload"]))
    if "inertial" in scan.least:
        least = scan.least["inertial"]
        rec.update({"inertial_min_eigenvalue": least, "inertial_consistent": least > 0.0})
    # How far the gradient gain could grow before the sampled update turns unstable
    # (< 1: above the bound; None: no gradient term), from the scenario's guard.
    margin = ctx.get("gain_margin")
    rec["stable_gain_margin"] = None if margin is None else float(margin)
    rec.update(scan.div.result())
    if "plant.qd" in res:
        rec.update(joint_limit_metrics(ctx["robot"], res))
    return rec


def fastest_joint(r: dict[str, Any]) -> tuple[int, float] | None:
    """(joint, 1-based; its largest speed over its datasheet limit) of a run record, the
    joint nearest its speed limit; None for older records and robots without limits."""
    ratios = {j: v for j, v in enumerate(r.get("speed_ratio_per_joint") or [], start=1)
              if v is not None}
    if not ratios:
        return None
    joint = max(ratios, key=ratios.__getitem__)
    return joint, ratios[joint]
