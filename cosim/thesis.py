"""The thesis chapter-6 study: CTC against adaptive CTC on the IRB 6620.

Fourteen runs (thesis §6.6 and §6.7): joint-space sines with controller masses x1, x1.5,
x2, x0.5 and the operational-space ellipse with x1, x1.5, x2, each with CTC and with
ACTC at the thesis's settings (Kp = 100, Kv = 20, Gamma = 500 I). The report adds the
recommended ACTC gain (per-link Gamma_i = gamma m_i^2, docs/references.md §3) beside them.
"""

from __future__ import annotations

from typing import Any

JOINT_FACTORS = ("1", "1.5", "2", "0.5")
ELLIPSE_FACTORS = ("1", "1.5", "2")
THESIS_CASES = [f"joint_{c}_x{f}" for f in JOINT_FACTORS for c in ("ctc", "actc")] + [
    f"ellipse_{c}_x{f}" for f in ELLIPSE_FACTORS for c in ("ctc", "actc")]
RECOMMENDED_CASES = [f"joint_actc-scaled_x{f}" for f in JOINT_FACTORS if f != "1"] + [
    f"ellipse_actc-scaled_x{f}" for f in ELLIPSE_FACTORS if f != "1"]


def acceptance(records: list[dict[str, Any]]) -> dict[str, bool]:
    """The study's claims: ACTC beats CTC in every mismatched case; both small when exact."""
    out: dict[str, bool] = {}
    for study in ("joint", "operational"):
        rows = [r for r in records if r["study"] == study]
        for f in sorted({r["mass_factor"] for r in rows}):
            by = {r["controller"]: r for r in rows if r["mass_factor"] == f}
            if "ctc" in by and "actc" in by:
                if f == 1.0:
                    out[f"{study} x{f:g}: both small (< 1e-3 rad)"] = (
                        by["ctc"]["rms_error_rad"] < 1e-3 and by["actc"]["rms_error_rad"] < 1e-3)
                else:
                    out[f"{study} x{f:g}: ACTC below CTC"] = (
                        by["actc"]["rms_error_rad"] < by["ctc"]["rms_error_rad"])
    return out


def _report(records: list[dict[str, Any]], extra: list[dict[str, Any]],
            checks: dict[str, bool], figures: list[str], wall: float) -> str:
    lines = ["# CTC against adaptive CTC on the ABB IRB 6620 (thesis chapter 6)", "",
             "Settings: Kp = 100, Kv = 20 (thesis §6.4), ACTC Gamma = 500 I (thesis §6.5), "
             "1 kHz, torque limits of thesis Table 6.2, plant = the IRB 6620 estimate "
             "(plant/data/irb6620.json); the controller's model has every mass and inertia "
             "scaled by the mass factor.", "",
             "| study | mass factor | controller | RMS error [rad] | max error [rad] | "
             "tip RMS [m] | saturation | final mass error |",
             "|---|---|---|---|---|---|---|---|"]
    for r in records + extra:
        tip = f"{r['tip_rms_error_m']:.3e}" if r["tip_rms_error_m"] is not None else "-"
        ctrl = r["controller"] + ("-scaled" if r.get("gamma_mode") == "scaled" else "")
        lines.append(f"| {r['study']} | x{r['mass_factor']:g} | {ctrl} | "
                     f"{r['rms_error_rad']:.3e} | {r['max_error_rad']:.3e} | {tip} | "
                     f"{r['saturation_ratio']:.3f} | {r['final_mass_error']:.3f} |")
    lines += ["", "Rows marked `actc-scaled` use the recommended per-link gain Gamma_i = "
              "gamma m_i^2 (docs/references.md §3), not the thesis's scalar Gamma.", "",
              "## Checks", ""]
    lines += [f"- {'PASS' if ok else 'FAIL'}: {name}" for name, ok in checks.items()]
    lines += ["", f"Simulation wall time: {wall:.1f} s.", ""]
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures]
    for r in records + extra:
        for f in r.get("figures", []):
            lines.append(f"![{r['scenario']} {f}]({r['scenario']}/{f})")
    return "\n".join(lines) + "\n"


def run_study(*args: Any, **kwargs: Any) -> dict[str, Any]:
    """The study runner (cosim/study.py), kept importable from here."""
    from .study import run_study as run

    return run(*args, **kwargs)
