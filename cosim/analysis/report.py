"""analyze(): the analysis as a JSON-able dict, its figures and its table, and the keys it
reads from a scenario; `soacosim analyze` (cosim/cli/analyze.py) prints and writes them.

Part of cosim.analysis (see its package docstring).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from plant.robot import Robot

from .linearize import OperatingPoint, _gain, linearize_core, linearize_fmu, operating_point
from .loop import JointLoop, _freq_response, _loop_matrices, alpha_locus, joint_loop
from .mimo import mimo_closed_loop, sampled_mimo_eigenvalues
from .prediction import StepComparison, holding_reference, step_prediction

# ====================================================================== report, figures
DEFAULTS = {"kp": 100.0, "kv": 20.0, "ts": 1e-3, "delay": 1, "alpha": 1.0, "step": 0.01,
            "duration": 1.5}


def _json_num(x: Any) -> Any:
    """JSON has no inf/NaN: write them as strings rather than non-standard tokens."""
    if isinstance(x, dict):
        return {k: _json_num(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_num(v) for v in x]
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def default_fmu_path() -> Path | None:
    """The plant FMU of the `fmu` package, or None when it cannot be built here."""
    try:
        import fmu

        return Path(fmu.default_fmu())
    except Exception:   # noqa: BLE001 - any failure means: fall back to the core
        return None


def analyze(robot: Robot, *, kp: Any = 100.0, kv: Any = 20.0, ts: float = 1e-3,
            delay: int = 1, alpha: float = 1.0, q: Any = None, fmu_path: str | Path | None = None,
            step: float = 0.01, duration: float = 1.5, out_dir: str | Path | None = None,
            notes: Sequence[str] = ()) -> dict[str, Any]:
    """Everything `soacosim analyze` reports, as a JSON-ready dict; with `out_dir`, also
    writes analysis.json and the figures there. `fmu_path` None: the core is the plant (for
    the linearisation and the step run), flagged in the result."""
    n = robot.dof
    kp_v = _gain(kp, n, "kp")
    kv_v = _gain(kv, n, "kv")
    if not np.isfinite(alpha) or alpha <= 0.0:
        raise ValueError(f"alpha (mass factor) must be finite and > 0, got {alpha}")
    op = operating_point(robot, q)
    model = robot.scaled(alpha)
    flags: list[str] = list(notes)
    joints, loops = _joint_entries(robot, kp_v, kv_v, alpha, ts, delay, flags)
    plant_source = "fmu" if fmu_path is not None else "core central differences"
    lin, fmu_check = _plant_linearization(robot, op, fmu_path, flags)
    mimo = _mimo_entry(robot, model, lin, op, kp_v, kv_v, ts, delay, alpha, flags)

    comparison = None
    if step > 0.0 and not all(jl.stable for jl in loops):
        flags.append("step run skipped: the sampled loop is unstable")
    elif step > 0.0:
        plant: Robot | Path = Path(fmu_path) if fmu_path is not None else robot
        comparison = step_prediction(plant, model, kp=kp_v, kv=kv_v, ts=ts, delay=delay,
                                     q0=op.q, step=step, duration=duration, start="settled",
                                     robot=robot, alpha=alpha)
        flags.extend(comparison.flags)

    result: dict[str, Any] = {
        "robot": robot.name,
        "settings": {"kp": kp_v.tolist(), "kv": kv_v.tolist(), "ts": ts, "delay": delay,
                     "alpha": alpha, "step": step, "duration": duration},
        "operating_point": {"q": op.q.tolist(), "qd": op.qd.tolist(), "tau": op.tau.tolist()},
        "plant_linearization": plant_source,
        "fmu_vs_core": fmu_check,
        "joints": joints,
        # the robot's alpha_max is the smallest joint's; undefined if any loop is unstable
        "alpha_max": None if any(j["alpha_max"] is None for j in joints) else _json_num(
            min(math.inf if j["alpha_max"] == "inf" else float(j["alpha_max"])
                for j in joints)),
        "mimo": mimo,
        "step": None if comparison is None else _json_num(comparison.summary()),
        "flags": flags,
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        result["figures"] = write_figures(out, kp_v, kv_v, ts, delay, alpha, loops, comparison)
        (out / "analysis.json").write_text(json.dumps(_json_num(result), indent=2) + "\n")
    return _json_num(result)


def _joint_entries(robot: Robot, kp_v: np.ndarray, kv_v: np.ndarray, alpha: float,
                   ts: float, delay: int, flags: list[str]
                   ) -> tuple[list[dict[str, Any]], list[JointLoop]]:
    """Per joint: its report entry (the sampled and continuous loops at alpha, alpha_max and
    alpha_min of the sampled loop at alpha = 1) and its sampled loop; the joints' flags
    appended to `flags`."""
    joints = []
    loops = []
    for j in range(robot.dof):
        sampled = joint_loop(kp_v[j], kv_v[j], alpha=alpha, ts=ts, delay=delay)
        nominal = joint_loop(kp_v[j], kv_v[j], alpha=1.0, ts=ts, delay=delay)
        cont = joint_loop(kp_v[j], kv_v[j], alpha=alpha)
        loops.append(sampled)
        entry = {"joint": j + 1, "name": robot.joint_names[j], "sampled": sampled.summary(),
                 "continuous": cont.summary(), "alpha_max": nominal.alpha_max,
                 "alpha_min": nominal.alpha_min}
        entry = _json_num(entry)
        joints.append(entry)
        for f in sampled.flags:
            flags.append(f"joint {j + 1}: {f}")
        if nominal.stable and nominal.alpha_max is not None and alpha >= nominal.alpha_max:
            flags.append(f"joint {j + 1}: UNSTABLE: alpha = {alpha} >= alpha_max = "
                         f"{nominal.alpha_max:.4g}")
    return joints, loops


def _plant_linearization(robot: Robot, op: OperatingPoint, fmu_path: str | Path | None,
                         flags: list[str]) -> tuple[ct.StateSpace, dict[str, float] | None]:
    """The plant's A, B at `op`: from the FMU (and its largest relative differences from the
    core's central differences), or from the core alone, flagged, without an FMU."""
    if fmu_path is None:
        flags.append("no plant FMU: the linearisation and the step run use the core")
        return linearize_core(robot, op), None
    lin = linearize_fmu(fmu_path, op, robot=robot)
    ref = linearize_core(robot, op)
    fmu_check = {
        "A_max_rel_diff": float(np.max(np.abs(lin.A - ref.A)) / np.max(np.abs(ref.A))),
        "B_max_rel_diff": float(np.max(np.abs(lin.B - ref.B)) / np.max(np.abs(ref.B))),
    }
    return lin, fmu_check


def _eig_list(e: np.ndarray) -> list[list[float]]:
    e = np.sort_complex(e)
    return [[float(v.real), float(v.imag)] for v in e]


def _mimo_entry(robot: Robot, model: Robot, lin: ct.StateSpace, op: OperatingPoint,
                kp_v: np.ndarray, kv_v: np.ndarray, ts: float, delay: int, alpha: float,
                flags: list[str]) -> dict[str, Any]:
    """The report's "mimo": the linearised plant closed by the mismatched model's CTC law,
    continuous and sampled, beside the exact model's loop and its expected eigenvalues;
    instability appended to `flags`."""
    n = robot.dof
    # the mismatched loop rests at op only with the reference that holds it there
    mimo = mimo_closed_loop(lin, model, op, kp_v, kv_v,
                            q_d=holding_reference(robot, model, op.q, kp_v))
    exact = mimo_closed_loop(lin, robot, op, kp_v, kv_v)
    if not mimo.stable:
        flags.append(f"UNSTABLE MIMO linearisation with alpha = {alpha}")
    z_mimo = sampled_mimo_eigenvalues(lin, mimo.law, ts, delay)
    sampled_stable = bool(np.max(np.abs(z_mimo)) < 1.0)
    if not sampled_stable:
        flags.append(f"UNSTABLE sampled MIMO linearisation (Ts = {ts}, delay {delay}, "
                     f"alpha = {alpha}): max |z| = {np.max(np.abs(z_mimo)):.6g}")
    expected = np.concatenate([np.roots([1.0, kv_v[j], kp_v[j]]) for j in range(n)])
    return {
        "eigenvalues": _eig_list(mimo.eigenvalues),
        "stable": mimo.stable,
        "law_linearization": mimo.law.method,
        "exact_model_eigenvalues": _eig_list(exact.eigenvalues),
        "expected_exact": _eig_list(expected),
        "sampled_eigenvalues_z": _eig_list(z_mimo),
        "sampled_max_abs_z": float(np.max(np.abs(z_mimo))),
        "sampled_stable": sampled_stable,
    }


def _save(fig: Any, out: Path, name: str) -> str:
    """Write and close one figure; returns its file name."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def write_figures(out: Path, kp: np.ndarray, kv: np.ndarray, ts: float, delay: int,
                  alpha: float, loops: list[JointLoop],
                  comparison: StepComparison | None) -> list[str]:
    """Root locus over alpha, Bode of alpha L, step responses, prediction vs simulation."""
    import matplotlib

    matplotlib.use("Agg")

    # joints with identical gains share one curve
    distinct = sorted({(float(kp[j]), float(kv[j])) for j in range(kp.size)})
    written = [_root_locus_figure(out, distinct, kp, kv, ts, delay, alpha),
               _bode_figure(out, distinct, ts, delay, alpha),
               _step_figure(out, distinct, ts, delay, alpha)]
    if comparison is not None:
        written.append(_prediction_figure(out, comparison))
    return written


def _root_locus_figure(out: Path, distinct: list[tuple[float, float]], kp: np.ndarray,
                       kv: np.ndarray, ts: float, delay: int, alpha: float) -> str:
    """The poles over alpha: sampled (z and s = ln(z)/Ts near the origin) and continuous."""
    import matplotlib.pyplot as plt

    fig, (ax_z, ax_zoom, ax_s) = plt.subplots(1, 3, figsize=(15, 5))
    th = np.linspace(0, 2 * np.pi, 400)
    ax_z.plot(np.cos(th), np.sin(th), "k:", lw=0.8)
    for i, (kpj, kvj) in enumerate(distinct):
        color = f"C{i}"
        nominal = joint_loop(kpj, kvj, ts=ts, delay=delay)
        top = nominal.alpha_max if nominal.alpha_max and math.isfinite(nominal.alpha_max) else 10
        alphas = np.geomspace(1e-2, 1.5 * top, 600)
        P = alpha_locus(kpj, kvj, alphas, ts=ts, delay=delay)
        # the z-plane poles near z = 1 as s = ln(z) / Ts, where alpha ~ 1 lives
        with np.errstate(divide="ignore"):
            S = np.log(P.astype(complex)) / ts
        Pc = alpha_locus(kpj, kvj, alphas)
        for ax_, data in ((ax_z, P), (ax_zoom, S), (ax_s, Pc)):
            ax_.plot(data.real.ravel(), data.imag.ravel(), ".", ms=1.5, color=color,
                     label=f"kp={kpj:g}, kv={kvj:g}")
        for a, mk in ((1.0, "o"), (alpha, "s"), (top, "x")):
            pa = alpha_locus(kpj, kvj, [a], ts=ts, delay=delay)[0]
            with np.errstate(divide="ignore"):
                sa = np.log(pa.astype(complex)) / ts
            ax_z.plot(pa.real, pa.imag, mk, mfc="none", color="k", label=f"alpha={a:.3g}")
            ax_zoom.plot(sa.real, sa.imag, mk, mfc="none", color="k", label=f"alpha={a:.3g}")
    wlim = 4.0 * max(float(np.max(np.sqrt(np.abs(kp)))), float(np.max(np.abs(kv))), 1.0)
    ax_zoom.set(xlim=(-wlim, 0.2 * wlim), ylim=(-wlim, wlim))
    ax_zoom.axvline(0, color="k", lw=0.5)
    ax_z.set(title=f"sampled loop, Ts={ts:g} s, delay {delay}: poles over alpha",
             xlabel="Re z", ylabel="Im z", aspect="equal")
    ax_zoom.set(title="the same poles as s = ln(z)/Ts (near the origin)", xlabel="Re s",
                ylabel="Im s")
    ax_s.set(title="continuous loop: poles over alpha", xlabel="Re s", ylabel="Im s")
    for ax_ in (ax_z, ax_zoom, ax_s):
        handles, labels = ax_.get_legend_handles_labels()
        keep = {lab: h for h, lab in zip(handles, labels, strict=True)}
        ax_.legend(keep.values(), keep.keys(), fontsize=7)
    return _save(fig, out, "root_locus.png")


def _bode_figure(out: Path, distinct: list[tuple[float, float]], ts: float, delay: int,
                 alpha: float) -> str:
    """Bode of alpha L, sampled and continuous, with the margins where they are read."""
    import matplotlib.pyplot as plt

    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for kpj, kvj in distinct:
        jl = joint_loop(kpj, kvj, alpha=alpha, ts=ts, delay=delay)
        w = np.geomspace(0.05 * max(math.sqrt(abs(kpj)), 1e-3), math.pi / ts, 800)
        A, B, C = _loop_matrices(kpj, kvj, ts, delay)
        L = alpha * _freq_response(A, B, C, np.exp(1j * w * ts))
        Lc = alpha * _freq_response(*_loop_matrices(kpj, kvj, None, 0), 1j * w)
        ax_m.semilogx(w, 20 * np.log10(np.abs(L)), label=f"sampled, kp={kpj:g}, kv={kvj:g}")
        ax_m.semilogx(w, 20 * np.log10(np.abs(Lc)), "--", label="continuous")
        ax_p.semilogx(w, np.degrees(np.unwrap(np.angle(L))), label="sampled")
        ax_p.semilogx(w, np.degrees(np.unwrap(np.angle(Lc))), "--", label="continuous")
        if jl.w_phase_crossover:
            ax_m.axvline(jl.w_phase_crossover, color="r", lw=0.6)
            ax_m.annotate(f"GM {jl.gain_margin:.3g}", (jl.w_phase_crossover, 0), fontsize=8)
        if jl.w_gain_crossover:
            ax_p.axvline(jl.w_gain_crossover, color="g", lw=0.6)
            ax_p.annotate(f"PM {jl.phase_margin:.1f} deg", (jl.w_gain_crossover, -180),
                          fontsize=8)
    ax_m.axhline(0, color="k", lw=0.5)
    ax_p.axhline(-180, color="k", lw=0.5)
    ax_m.set(ylabel="|alpha L| [dB]", title=f"loop at the plant input, alpha={alpha:g}")
    ax_p.set(ylabel="phase [deg]", xlabel="omega [rad/s]")
    ax_m.legend(fontsize=7)
    return _save(fig, out, "bode.png")


def _step_figure(out: Path, distinct: list[tuple[float, float]], ts: float, delay: int,
                 alpha: float) -> str:
    """The sampled loop's response to a step of q_d at a few mass factors and at alpha."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    # 1 s, and at least 20 samples: a slow sample time (an unstable loop) still plots
    t = ts * np.arange(max(int(round(1.0 / ts)), 20))
    for kpj, kvj in distinct:
        for a in sorted({0.5, 1.0, 1.5, alpha}):
            jl = joint_loop(kpj, kvj, alpha=a, ts=ts, delay=delay)
            resp = ct.step_response(jl.closed, T=t)
            ax.plot(resp.time, resp.outputs[0, 0], label=f"alpha={a:g}, kp={kpj:g}, kv={kvj:g}")
    ax.set(xlabel="t [s]", ylabel="q / step", title="sampled loop: step of q_d")
    ax.legend(fontsize=7)
    return _save(fig, out, "step.png")


def _prediction_figure(out: Path, comparison: StepComparison) -> str:
    """The step run's error beside its linear prediction, and their difference."""
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for j in range(comparison.e_sim.shape[1]):
        line, = ax1.plot(comparison.t, comparison.e_sim[:, j], label=f"joint {j + 1}")
        ax1.plot(comparison.t, comparison.e_pred[:, j], "--", color=line.get_color())
        ax2.plot(comparison.t, comparison.e_sim[:, j] - comparison.e_pred[:, j],
                 color=line.get_color())
    if comparison.run.first_saturation is not None:
        for ax_ in (ax1, ax2):
            ax_.axvline(comparison.run.first_saturation[0], color="r", lw=1.0)
    ax1.set(ylabel="error deviation [rad]",
            title=f"step: simulation (solid) vs linear prediction (dashed), "
                  f"start={comparison.start}")
    ax2.set(xlabel="t [s]", ylabel="simulation - prediction")
    ax1.legend(fontsize=7)
    return _save(fig, out, "prediction.png")


def _read_scenario(path: str | Path) -> dict[str, Any]:
    """The keys `analyze` reads from a scenario: [controller] kp, kv, mass_factor, type;
    [plant] mass_factor, fmu; [robot] model, urdf; [master] step. The loop's alpha is
    controller.mass_factor / plant.mass_factor: scaling every mass of plant and model alike
    leaves M_hat^-1 M and M^-1 g, so the loop, unchanged. Read through cosim.scenario:
    names of shipped scenarios work, the whole file is checked, a key it leaves out has the
    scenario's default."""
    from ..scenario import load, robot_of

    got: dict[str, Any] = {}
    sc = load(path)
    ctrl, plant, master = sc["controller"], sc["plant"], sc["master"]
    got["robot"] = robot_of(sc)
    if plant["fmu"] != "default":
        fmu_file = Path(plant["fmu"])
        if not fmu_file.is_absolute() and sc.path is not None:
            fmu_file = sc.path.parent / fmu_file
        got["fmu"] = fmu_file
    elif sc["robot"]["model"] != "irb6620":
        got["fmu"] = None
    got["controller_type"] = ctrl["type"]
    got["kp"], got["kv"] = ctrl["kp"], ctrl["kv"]
    got["alpha"] = float(ctrl["mass_factor"]) / float(plant["mass_factor"])
    got["ts"] = master["step"]
    return got


def format_table(res: dict[str, Any]) -> str:
    """The per-joint margins table that `soacosim analyze` prints, from `analyze`'s result:
    gains, dominant ω_n and ζ, gain and phase margins, bandwidth and α_max."""
    s = res["settings"]
    lines = [f"{res['robot']}: Ts={s['ts']} s, delay={s['delay']}, alpha={s['alpha']}, "
             f"plant linearisation: {res['plant_linearization']}",
             f"{'joint':>5} {'kp':>8} {'kv':>7} {'wn':>8} {'zeta':>6} {'GM':>8} {'PM deg':>7} "
             f"{'bw rad/s':>9} {'alpha_max':>9}"]

    def f(x: Any, fmt: str) -> str:
        return x if isinstance(x, str) else ("-" if x is None else format(x, fmt))

    for j in res["joints"]:
        sm = j["sampled"]
        wn, zt = sm["dominant_wn"], sm["dominant_zeta"]
        lines.append(f"{j['joint']:>5} {f(sm['kp'], '8.4g')} {f(sm['kv'], '7.4g')} "
                     f"{f(wn, '8.4g')} {f(zt, '6.3f')} {f(sm['gain_margin'], '8.4g')} "
                     f"{f(sm['phase_margin_deg'], '7.2f')} {f(sm['bandwidth'], '9.4g')} "
                     f"{f(j['alpha_max'], '9.4g')}")
    eig = res["mimo"]["eigenvalues"]
    lines.append("MIMO closed-loop eigenvalues: " + ", ".join(
        f"{re:.4g}{im:+.3g}j" if abs(im) > 1e-9 else f"{re:.4g}" for re, im in eig))
    if res["step"] is not None:
        st = res["step"]
        lines.append(f"step prediction ({st['start']} start): max deviation "
                     f"{100 * st['relative_deviation']:.3g} % of the peak "
                     f"{st['peak_error']:.4g} rad; saturated: {st['saturated']}")
    for flag in res["flags"]:
        lines.append(f"FLAG: {flag}")
    return "\n".join(lines)

