"""The thesis chapter-6 study: CTC against adaptive CTC on the IRB 6620.

Fourteen runs (thesis §6.6 and §6.7): joint-space sines with controller masses x1, x1.5,
x2, x0.5 and the operational-space ellipse with x1, x1.5, x2, each with CTC and with
ACTC at the thesis's settings (Kp = 100, Kv = 20, Gamma = 500 I). Beside them, in the
same summary: ACTC with the recommended default adaptation (`actc-recommended`: composite
least squares on the torque prediction error, docs/references.md §3) and Slotine-Li
(`slotine-li`, K_D scaled by the model's inertia) in the same seven cases; the payload
case; and the excitation case (`study: "excitation"`): CTC and the default adaptive
setting on the optimised Fourier-series trajectory (cosim/trajectories/).
"""

from __future__ import annotations

from typing import Any

from ..report.metrics import fastest_joint

JOINT_FACTORS = ("1", "1.5", "2", "0.5")
ELLIPSE_FACTORS = ("1", "1.5", "2")
THESIS_CASES = [f"joint_{c}_x{f}" for f in JOINT_FACTORS for c in ("ctc", "actc")] + [
    f"ellipse_{c}_x{f}" for f in ELLIPSE_FACTORS for c in ("ctc", "actc")]
# The default adaptive setting and Slotine-Li in every thesis case.
RECOMMENDED_CASES = [f"joint_{c}_x{f}" for c in ("actc-recommended", "slotine-li")
                     for f in JOINT_FACTORS] + [
    f"ellipse_{c}_x{f}" for c in ("actc-recommended", "slotine-li") for f in ELLIPSE_FACTORS]
# The payload study: the rated 150 kg at an offset CoM, the controller's model without it.
PAYLOAD_CASES = [f"payload_{c}" for c in ("ctc", "actc-recommended", "payload-adaptive")]
PAYLOAD_MASS_TOLERANCE = 0.05   # relative
PAYLOAD_COM_TOLERANCE_M = 0.01
PAYLOAD_SETTLED_GAIN = 10.0
# The excitation study: the optimised excitation trajectory
# (controllers.optimise_excitation), on which every link estimate of the default adaptive
# setting must converge; beside it the gradient law with Gamma_i = 5 m_i^2 (`actc-scaled`),
# whose estimates show what the excitation changes (on the joint sines its link-1 estimate
# does not move in 20 s).
EXCITATION_FACTORS = ("1.5", "2", "0.5")
EXCITATION_CASES = [f"excitation_{c}_x{f}" for f in EXCITATION_FACTORS
                    for c in ("ctc", "actc-recommended")] + [
    f"excitation_actc-scaled_x{f}" for f in ("1.5", "2")]
# Full inertial adaptation beside its masses-only peer in the mismatched cases: it must do
# no worse. Not in the default study: numpy only, ~25 s of wall time a 20 s run (README);
# run_study(out, cases=INERTIAL_CASES + the peers and CTC) measures the claim, and
# `acceptance` checks it whenever the rows are present.
INERTIAL_PEERS = {"actc-inertial": "actc-recommended", "slotine-li-inertial": "slotine-li"}
INERTIAL_CASES = [f"joint_{c}_x{f}" for c in INERTIAL_PEERS for f in ("1.5", "2", "0.5")] + [
    f"ellipse_{c}_x{f}" for c in INERTIAL_PEERS for f in ("1.5", "2")]
# "No worse": within 1 % of the peer's RMS. Where both sit at the exact-model floor (ACTC
# composite, 8.7e-5 rad joint) changes of the estimate by 1e-4 move the RMS by a few per
# mille (tests/test_controllers_inertial.py NO_WORSE, the same margin).
INERTIAL_NO_WORSE = 1.01
ADAPTIVE = ("actc", "actc-recommended", "slotine-li", *INERTIAL_PEERS)

# Acceptance: each adaptive law against CTC in the same mismatched case.
WHOLE_GAIN = 10.0          # actc-recommended: whole-run RMS at least 10x below CTC's
SETTLED_GAIN = 100.0       # actc-recommended: settled RMS at least 100x below CTC's
SLOTINE_SETTLED_GAIN = 10.0
ESTIMATE_TOLERANCE = 0.05  # links 3-6 within 5 % at x1.5 and x2
CONVERGED_LINKS = (2, 3, 4, 5)
STUDY_NAMES = {"joint": "joint", "operational": "ellipse"}


def acceptance(records: list[dict[str, Any]]) -> dict[str, bool]:
    """The study's claims, one check per claim and case (only for the runs present)."""
    out: dict[str, bool] = {}
    for study in ("joint", "operational"):
        rows = [r for r in records if r["study"] == study]
        for f in sorted({r["mass_factor"] for r in rows}):
            by = {r["controller"]: r for r in rows if r["mass_factor"] == f}
            case = f"{study} x{f:g}"
            for ctrl, r in by.items():
                if "diverged" in r and ctrl in ADAPTIVE:
                    out[f"{case}: {ctrl} did not diverge"] = not r["diverged"]
            ctc = by.get("ctc")
            if ctc is None:
                continue
            if "actc" in by:
                if f == 1.0:
                    out[f"{case}: both small (< 1e-3 rad)"] = (
                        ctc["rms_error_rad"] < 1e-3 and by["actc"]["rms_error_rad"] < 1e-3)
                else:
                    out[f"{case}: ACTC below CTC"] = (
                        by["actc"]["rms_error_rad"] < ctc["rms_error_rad"])
            if f == 1.0:
                continue
            rec = by.get("actc-recommended")
            if rec is not None:
                out[f"{case}: actc-recommended >= {WHOLE_GAIN:g}x below CTC (whole RMS)"] = (
                    WHOLE_GAIN * rec["rms_error_rad"] <= ctc["rms_error_rad"])
                out[f"{case}: actc-recommended >= {SETTLED_GAIN:g}x below CTC (settled RMS)"] = (
                    SETTLED_GAIN * rec["rms_error_settled_rad"] <= ctc["rms_error_settled_rad"])
                out[f"{case}: actc-recommended never saturates"] = rec["saturation_ratio"] == 0.0
                ratios = rec["estimate_ratio"]
                if f in (1.5, 2.0):
                    out[f"{case}: actc-recommended links 3-6 within "
                        f"{ESTIMATE_TOLERANCE:.0%} of the truth"] = all(
                        abs(ratios[k] - 1.0) <= ESTIMATE_TOLERANCE for k in CONVERGED_LINKS)
                # links 1 and 2 too: stricter than the claim above (links 3-6), which is
                # all these trajectories are required to excite
                out[f"{case}: actc-recommended all six links within "
                    f"{ESTIMATE_TOLERANCE:.0%} of the truth"] = all(
                    abs(x - 1.0) <= ESTIMATE_TOLERANCE for x in ratios[:6])
            sl = by.get("slotine-li")
            if sl is not None:
                out[f"{case}: slotine-li >= {SLOTINE_SETTLED_GAIN:g}x below CTC (settled RMS)"] = (
                    SLOTINE_SETTLED_GAIN * sl["rms_error_settled_rad"]
                    <= ctc["rms_error_settled_rad"])
                out[f"{case}: slotine-li never saturates"] = sl["saturation_ratio"] == 0.0
            for ctrl, peer in INERTIAL_PEERS.items():
                r, p = by.get(ctrl), by.get(peer)
                if r is None:
                    continue
                out[f"{case}: {ctrl} physically consistent at every logged step"] = bool(
                    r.get("inertial_consistent"))
                out[f"{case}: {ctrl} never saturates"] = r["saturation_ratio"] == 0.0
                if p is not None:  # the extra parameters must not cost accuracy
                    for key, what in (("rms_error_rad", "whole"),
                                      ("rms_error_settled_rad", "settled")):
                        out[f"{case}: {ctrl} no worse than {peer} ({what} RMS)"] = (
                            r[key] <= INERTIAL_NO_WORSE * p[key])
    rows = [r for r in records if r["study"] == "excitation"]
    for f in sorted({r["mass_factor"] for r in rows}):
        by = {r["controller"]: r for r in rows if r["mass_factor"] == f}
        case = f"excitation x{f:g}"
        for ctrl, r in by.items():
            if ctrl != "ctc":
                out[f"{case}: {ctrl} did not diverge"] = not r["diverged"]
        rec = by.get("actc-recommended")
        if rec is None:
            continue
        out[f"{case}: actc-recommended all six links within {ESTIMATE_TOLERANCE:.0%} of the "
            f"truth"] = all(abs(x - 1.0) <= ESTIMATE_TOLERANCE for x in rec["estimate_ratio"][:6])
        out[f"{case}: actc-recommended never saturates"] = rec["saturation_ratio"] == 0.0
    by = {r["controller"]: r for r in records if r["study"] == "payload"}
    pay, ctc = by.get("payload-adaptive"), by.get("ctc")
    if pay is not None:
        out["payload: payload-adaptive did not diverge"] = not pay["diverged"]
        out["payload: estimates physically consistent at every logged step"] = pay[
            "payload_consistent"]
        out[f"payload: mass within {PAYLOAD_MASS_TOLERANCE:.0%}"] = (
            pay["payload_mass_error"] <= PAYLOAD_MASS_TOLERANCE)
        out[f"payload: CoM within {100 * PAYLOAD_COM_TOLERANCE_M:g} cm"] = (
            pay["payload_com_error_m"] <= PAYLOAD_COM_TOLERANCE_M)
        if ctc is not None:
            out[f"payload: payload-adaptive >= {PAYLOAD_SETTLED_GAIN:g}x below CTC "
                f"(settled RMS)"] = (PAYLOAD_SETTLED_GAIN * pay["rms_error_settled_rad"]
                                     <= ctc["rms_error_settled_rad"])
    return out


def _ratio(ctc: dict[str, Any] | None, r: dict[str, Any], key: str) -> str:
    if ctc is None or r is ctc or r[key] <= 0.0:
        return "-"
    x = ctc[key] / r[key]
    return f"{x:.0f}x" if x >= 10.0 else f"{x:.2g}x"


CONTROLLER_ORDER = {"ctc": 0, "actc": 1, "actc-recommended": 2, "slotine-li": 3,
                    "payload-adaptive": 4}


def table(records: list[dict[str, Any]]) -> list[str]:
    """The markdown table of the study: whole and settled RMS side by side, per case and
    controller, with the factor below CTC in the same case."""
    lines = ["| study | mass factor | controller | RMS 0-20 s [rad] | settled RMS [rad] | "
             "vs CTC (whole / settled) | max error [rad] | tip RMS [m] | saturation | "
             "diverged | final mass error | max speed / limit |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    studies = ("joint", "operational", "excitation", "payload")
    rows = sorted(records, key=lambda r: (studies.index(r["study"])
                                          if r["study"] in studies else 9, r["study"],
                                          ("1", "1.5", "2", "0.5").index(f"{r['mass_factor']:g}")
                                          if f"{r['mass_factor']:g}" in ("1", "1.5", "2", "0.5")
                                          else 9,
                                          CONTROLLER_ORDER.get(r["controller"], 9)))
    for r in rows:
        ctc = next((c for c in records if c["study"] == r["study"] and
                    c["mass_factor"] == r["mass_factor"] and c["controller"] == "ctc"), None)
        tip = f"{r['tip_rms_error_m']:.3e}" if r["tip_rms_error_m"] is not None else "-"
        settled = r.get("rms_error_settled_rad", r.get("rms_error_last_half_rad"))
        vs = (f"{_ratio(ctc, r, 'rms_error_rad')} / {_ratio(ctc, r, 'rms_error_settled_rad')}"
              if "rms_error_settled_rad" in r else "-")
        lines.append(f"| {r['study']} | x{r['mass_factor']:g} | {r['controller']} | "
                     f"{r['rms_error_rad']:.3e} | {settled:.3e} | {vs} | "
                     f"{r['max_error_rad']:.3e} | {tip} | {r['saturation_ratio']:.3f} | "
                     f"{'yes' if r.get('diverged') else 'no'} | {r['final_mass_error']:.3f} | "
                     f"{_speed(r)} |")
    return lines


def _speed(r: dict[str, Any]) -> str:
    """The largest joint speed over its datasheet limit, marked when above 1 (the plant left
    the robot's speed range; the run is kept in the table, flagged, not averaged away)."""
    fastest = fastest_joint(r)
    if fastest is None:
        return "-"
    joint, worst = fastest
    return f"**{worst:.2f} (joint {joint} over its limit)**" if worst > 1.0 else f"{worst:.2f}"


def report_text(records: list[dict[str, Any]], extra: list[dict[str, Any]],
            checks: dict[str, bool], figures: list[str], wall: float) -> str:
    """The study's `report.md`: the settings, one table row per run of `records` (the
    thesis cases) and `extra` (the other runs), every check with PASS/FAIL, the figures and
    the wall time."""
    lines = ["# CTC against adaptive CTC on the ABB IRB 6620 (thesis chapter 6)", "",
             "Settings: Kp = 100, Kv = 20 (thesis §6.4), ACTC Gamma = 500 I (thesis §6.5), "
             "1 kHz, torque limits of thesis Table 6.2, plant = the IRB 6620 estimate "
             "(plant/data/irb6620.json); the controller's model has every mass and inertia "
             "scaled by the mass factor. Settled RMS: over the last half (10-20 s).", ""]
    lines += table(records + extra)
    lines += ["", "Controllers: `ctc` computed torque (thesis ch. 4); `actc` adaptive CTC at "
              "the thesis's Gamma = 500 I (eq. 5.19); `actc-recommended` the default adaptive "
              "setting: composite adaptation, a bounded least-squares gain with forgetting on "
              "the torque prediction error (Slotine & Li 1989; docs/references.md §3), whose "
              "rate does not depend on the model's own masses; `slotine-li` Slotine & Li "
              "(1987) with K_D,i = 20 M_hat_ii(q0) and Gamma_i = m_i^2; `payload-adaptive` "
              "(payload study: the rated 150 kg at CoM [0.1, 0, 0.2] m in flange axes, a "
              "0.1 m sphere, the model without it) adaptive CTC estimating the payload's ten "
              "parameters with a pseudo-inertia projection; `actc-scaled` (excitation study) "
              "the gradient law eq. 5.19 with the per-link gain Gamma_i = 5 m_i^2 of the "
              "model's masses. Study `excitation`: the "
              "optimised Fourier-series trajectory of cosim/trajectories/"
              "irb6620_excitation.json (`soacosim excitation`: the condition number of the "
              "stacked masses-only regressor minimised within the ranges, speed and torque "
              "limits; it starts at rest).", ""]
    pay = [r for r in records + extra if r.get("payload_mass_estimate") is not None]
    for r in pay:
        lines.append(f"Payload estimate after {r['settled_from_s'] * 2:g} s: mass "
                     f"{r['payload_mass_estimate']:.2f} kg (error {r['payload_mass_error']:.2%}), "
                     f"CoM {[round(x, 4) for x in r['payload_com_estimate_m']]} m (error "
                     f"{1000 * r['payload_com_error_m']:.2f} mm), physically consistent at "
                     f"every logged step: {'yes' if r['payload_consistent'] else 'no'}.")
    lines += ["",
              "## Checks", ""]
    lines += [f"- {'PASS' if ok else 'FAIL'}: {name}" for name, ok in checks.items()]
    lines += ["", f"Simulation wall time: {wall:.1f} s.", ""]
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures]
    for r in records + extra:
        for f in r.get("figures", []):
            lines.append(f"![{r['scenario']} {f}]({r['scenario']}/{f})")
    return "\n".join(lines) + "\n"

