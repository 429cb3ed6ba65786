"""Linear analysis of the computed-torque loop (thesis section 4.3, eqs. 4.10-4.21).

Computed torque turns the arm into n decoupled double integrators (eq. 4.10), so with an
exact model the PD outer loop gives the closed-loop polynomial s^2 + K_v s + K_p per joint
(eqs. 4.16-4.19). With every mass and inertia of the controller's model scaled by alpha,
M_hat = alpha M and C_hat = alpha C, so the loop broken at the plant input is exactly
alpha * L and the error obeys e'' + alpha K_v e' + alpha K_p e = (1 - alpha)(qdd_d + M^-1 C):
the gain margin of the sampled loop at alpha = 1 is the largest tolerable mass
over-estimate alpha_max.

Everything stays in state space: python-control's `tf * ss` products are non-minimal and
its `margin` reads the -180 deg phase of a double integrator at DC as a phase crossover
(a gain margin of ~1e-9 for the sampled loop without delay), so the margins here come from
our own crossing search on the state-space frequency response, checked against the
closed-loop eigenvalues on both sides of every reported margin.

Modules: `linearize` (operating points, plant), `loop` (per-joint loop), `mimo` (the CTC
law linearised, MIMO loop), `prediction` (simulation oracle, step prediction), `report`
(analyze(), its figures and table).

Parts:

1. `linearize_fmu` / `linearize_core`: A, B of the plant at an operating point from the FMU's
   model-exchange directional derivatives, and from central differences of the core.
2. `joint_loop`: the per-joint loop, continuous or sampled (ZOH, z^-d computational delay),
   with alpha as a loop gain: poles, damping, natural frequency, margins, bandwidth, alpha_max.
3. `mimo_closed_loop`: the linearised plant closed by the linearised CTC law of a (possibly
   mismatched) model; its eigenvalues.
4. `step_prediction`: a small reference step run through a fixed-step sampled loop over the
   FMU (or the core) beside the exact linear prediction of the sampled loop.

The `soacosim analyze` command that drives them is cosim/cli/analyze.py; the library does
not import it (a command-line module sits above every library room).
"""

from __future__ import annotations

import importlib
from typing import Any

# submodule -> the names this package gives of it. They load on first use (PEP 562), so
# `soacosim` and its `analyze` command do not import python-control and scipy until they run.
_EXPORTS = {
    "linearize": ("_MARGIN_CHECK", "NOMINAL_POSE_6", "OperatingPoint", "_FmuME", "_gain",
                  "_plant_ss", "_vector", "default_pose", "linearize_core", "linearize_fmu",
                  "operating_point", "state_names"),
    "loop": ("JointLoop", "_freq_response", "_is_stable", "_loop_matrices", "_refine",
             "alpha_locus", "joint_loop"),
    "mimo": ("LawLinearization", "MimoLoop", "_affine_zoh", "ctc_law", "gravity_jacobian",
             "linearize_law", "mimo_closed_loop", "sampled_mimo_eigenvalues"),
    "prediction": ("CtcRun", "StepComparison", "_CorePlant", "_FmuPlant", "holding_reference",
                   "simulate_ctc", "simulate_ctc_master", "step_prediction"),
    "report": ("DEFAULTS", "_json_num", "_read_scenario", "analyze", "default_fmu_path",
               "format_table", "write_figures"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(name for name in _WHERE if not name.startswith("_"))


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
