"""The controller blocks of a scenario: one factory per kind of controller, all with the same
arguments and the same answer (`ControllerBlocks`), so that build.py wires every kind alike.

Kinds (`kind_of`): `ctc` (thesis Fig. 4.1: PD outer loop, inverse-dynamics inner loop),
`actc` (thesis Fig. 6.13, with its variants: gradient or composite adaptation, the link
masses or all ten inertial parameters estimated), `payload-adaptive` (`actc` with
`estimate = "payload"`), `slotine` (Slotine-Li) and `pd` (PD plus gravity). A factory reads
`[controller]` and the parts built before it (`Parts`) and reports what the metrics need:
the estimates' projection bounds and the sampled update's stability guard.
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant import Robot

from .robots import _robot_key, per_joint
from .schema import Scenario


@dataclass(frozen=True)
class Parts:
    """What a controller is designed from, built before it: the controller's own `model`
    (the robot at `[controller] mass_factor`), the true `plant` (only the stability guard
    reads it), the trajectory block `traj`, the start position `q0`, the PD gains `kp`, `kv`
    (per joint) and the scenario's name for messages (`where`)."""

    model: Robot
    plant: Robot
    traj: Any
    q0: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    where: str


@dataclass(frozen=True)
class ControllerBlocks:
    """A factory's answer: the `blocks`, added to the diagram in this order; `links` between
    them ("block.port" pairs); the output `tau` that goes to the plant; the estimates'
    projection bounds (m_min, m_max) or None; the stability guard's gain margin or None."""

    blocks: tuple[Any, ...]
    tau: str
    links: tuple[tuple[str, str], ...] = ()
    estimate_bounds: tuple[np.ndarray, np.ndarray] | None = None
    gain_margin: float | None = None


def controller_sample_time(sc: Scenario) -> float:
    """The adaptive laws' Euler update runs at [controller].sample_time, by default at every
    master step (check() made it a whole multiple of the step)."""
    c = sc["controller"]
    return c["sample_time"] if c["sample_time"] is not None else sc["master"]["step"]


def _gradient_gain(c: dict[str, Any], m_nom: np.ndarray) -> Any:
    """Gamma of the gradient law (eq. 5.19): `thesis` gamma I, or `scaled` gamma m_i^2 of the
    model's masses. The controller knows only its own model: gains scale with its masses."""
    import controllers as ctl

    return (ctl.AdaptiveCTC.gamma_scaled(m_nom, gamma=c["gamma"])
            if c["gamma_mode"] == "scaled" else c["gamma"])


def _mass_bounds(c: dict[str, Any], m_nom: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The projection bounds of the estimated masses, relative to the model's; with
    estimate = "inertial" every pseudo-inertia kept > 0 replaces them."""
    if c["estimate"] == "inertial":
        return None
    return c["m_min_factor"] * m_nom, c["m_max_factor"] * m_nom


def ctc(sc: Scenario, parts: Parts) -> ControllerBlocks:
    """Computed-torque control (thesis Fig. 4.1): PD outer loop, inverse-dynamics inner loop."""
    import controllers as ctl

    outer = ctl.PDOuterLoop(parts.kp, parts.kv, name="outer")
    inner = ctl.InverseDynamicsInnerLoop(parts.model, name="inner")
    return ControllerBlocks((outer, inner), "inner.tau", links=(("outer.u", "inner.u"),))


def actc(sc: Scenario, parts: Parts) -> ControllerBlocks:
    """Adaptive CTC (thesis Fig. 6.13) estimating the link masses or, with estimate =
    "inertial", all ten inertial parameters of every link."""
    import controllers as ctl

    c = sc["controller"]
    m_nom = parts.model.masses
    # Computed before the composite law with gamma = 0 drops it: gamma_mode = "scaled" with
    # gamma = 0 is refused here by gamma_scaled, as it always was.
    gamma = _gradient_gain(c, m_nom)
    no_gradient = c["adaptation"] == "composite" and c["gamma"] == 0
    if no_gradient:
        gamma = 0.0
    bounds = _mass_bounds(c, m_nom)
    block = ctl.AdaptiveCTC(parts.model, parts.kp, parts.kv, gamma, m_min=bounds and bounds[0],
                            m_max=bounds and bounds[1], sigma=c["sigma"],
                            adaptation=c["adaptation"], forgetting=c["forgetting"],
                            ls_prior=c["ls_prior"], sample_time=controller_sample_time(sc),
                            estimate=c["estimate"], name="actc")
    # The guard's bound is the masses law's (controllers.sampled_gain_limit); the natural
    # law of estimate = "inertial" has another, not derived: no guard.
    margin = None
    if not no_gradient and c["estimate"] != "inertial":
        margin = _gain_guard(sc, parts.plant, parts.kp, parts.kv, gamma, parts.traj,
                             parts.where)
    return ControllerBlocks((block,), "actc.tau", estimate_bounds=bounds, gain_margin=margin)


def payload_adaptive(sc: Scenario, parts: Parts) -> ControllerBlocks:
    """Adaptive CTC whose model has no payload: the payload's ten parameters are estimated
    (docs/references.md §3)."""
    import controllers as ctl

    c = sc["controller"]
    block = ctl.PayloadAdaptiveCTC(parts.model, parts.kp, parts.kv, forgetting=c["forgetting"],
                                   ls_prior=c["ls_prior"], name="actc")
    return ControllerBlocks((block,), "actc.tau")


def slotine_li(sc: Scenario, parts: Parts) -> ControllerBlocks:
    """Slotine-Li adaptive control: the sliding gain `lambda` and the damping K_D instead of
    the PD gains."""
    import controllers as ctl

    c = sc["controller"]
    n = parts.model.dof
    m_nom = parts.model.masses
    lam = per_joint(c["lambda"], n, "[controller].lambda", parts.where)
    # K_D scaled by the model's inertia (K_D,i = kd_inertia M_hat_ii(q0)): a plain
    # K_D = K_v = 20 is negligible on joints with M_ii of 300-470 kg m^2.
    kd = (per_joint(c["kd"], n, "[controller].kd", parts.where) if c["kd"] is not None
          else c["kd_inertia"] * np.diag(parts.model.mass_matrix(parts.q0)))
    composite = c["adaptation"] == "composite"  # estimate = "inertial" only (checked)
    gamma = 0.0 if composite else _gradient_gain(c, m_nom)
    bounds = _mass_bounds(c, m_nom)
    extra = ({"adaptation": "composite", "forgetting": c["forgetting"],
              "ls_prior": c["ls_prior"]} if composite else {})
    block = ctl.SlotineLi(parts.model, lam, kd, gamma, m_min=bounds and bounds[0],
                          m_max=bounds and bounds[1], sigma=c["sigma"],
                          sample_time=controller_sample_time(sc), estimate=c["estimate"],
                          name="slotine", **extra)
    return ControllerBlocks((block,), "slotine.tau", estimate_bounds=bounds)


def pd_gravity(sc: Scenario, parts: Parts) -> ControllerBlocks:
    """PD control plus the model's gravity torque."""
    import controllers as ctl

    return ControllerBlocks((ctl.PDGravity(parts.model, parts.kp, parts.kv, name="pd"),),
                            "pd.tau")


# The kind of controller -> its factory.
FACTORIES: dict[str, Callable[[Scenario, Parts], ControllerBlocks]] = {
    "ctc": ctc, "actc": actc, "payload-adaptive": payload_adaptive, "slotine": slotine_li,
    "pd": pd_gravity,
}


def kind_of(controller: dict[str, Any]) -> str:
    """The kind of controller a checked `[controller]` section names: its type, except that
    `actc` estimating a payload is `payload-adaptive` (another block, other parameters)."""
    if controller["type"] == "actc" and controller["estimate"] == "payload":
        return "payload-adaptive"
    return controller["type"]


def controller_blocks(sc: Scenario, parts: Parts) -> ControllerBlocks:
    """The controller blocks of the scenario, from the factory of its kind."""
    return FACTORIES[kind_of(sc["controller"])](sc, parts)


# The stability guard of an adaptive run (~0.1 s), computed once per process for the runs
# of a study or sweep on one worker. Keyed by every number it depends on (floats by their
# exact bytes), so a hit gives the same float as computing again.
_GUARDS: dict[str, float] = {}
GUARD_SAMPLES = 41


def _gain_guard(sc: Scenario, plant: Robot, kp: np.ndarray, kv: np.ndarray, gamma: Any,
                traj: Any, where: str) -> float:
    """The stability guard of the sampled ACTC update (docs/references.md §3): the factor
    by which the gradient gain could grow before the sampled loop, frozen along the
    desired trajectory at the estimates' converged point (the plant's masses), turns
    unstable (`controllers.sampled_gain_limit`). Below 1 the gain is above the bound:
    warn, and the run will most likely be flagged diverged."""
    import controllers as ctl

    times = np.linspace(0.0, sc["master"]["duration"], GUARD_SAMPLES)
    sampled = traj.sample(times)
    step = sc["master"]["step"]
    key = hashlib.sha256("|".join(
        [_robot_key(plant), repr(step)] + [np.asarray(a, dtype=float).tobytes().hex()
                                           for a in (kp, kv, gamma, *sampled)]).encode()
    ).hexdigest()
    margin = _GUARDS.get(key)
    if margin is None:
        margin = _GUARDS[key] = ctl.sampled_gain_limit(
            plant, kp, kv, gamma, zip(*sampled, strict=True), step)
    if margin < 1.0:
        # stacklevel: the warning names the line that called build_diagram (guard <- actc
        # factory <- controller_blocks <- build_diagram <- caller)
        warnings.warn(f"{where}: [controller].gamma is {1.0 / margin:.2g}x above the stable "
                      f"gain of the sampled adaptive update at [master].step = "
                      f"{sc['master']['step']} s (docs/references.md §3); expect the "
                      f"estimates to diverge", stacklevel=5)
    return margin
