"""Native kernels of the shipped blocks, for the native engine (native_engine.py).

`kernel_for(block, period)` returns a `cosim.core._engine.Kernel` that behaves exactly like
`block` as the Python master drives it (validate_inputs off, the master checking every
signal), built from the block's own parameters and precomputed arrays so that the same
floating-point operations run in the same order (controllers/cpp/kernels.cpp). It returns
None for anything it does not reproduce exactly: another class (a subclass too), a method
replaced on the instance, an option the kernel does not implement (AdaptiveCTC with
native=False or an estimate other than the link masses, PayloadAdaptiveCTC: its numpy.linalg
solve and eigen-decomposition, docs/native-kernels.md); the engine then
calls that block back in Python (a "mixed" run). `sync_back(block, kernel)` leaves the block's
observable state (estimates, gain, delay state) where the Python master would have.

`python -m cosim.native_kernels --include` prints the folder of the installed C header
soacosim_kernel.h, for building a user kernel (docs/native-kernels.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

# Absolute: `python -m cosim.native_kernels` runs this file under its old name, where a
# relative import would look in cosim/ rather than cosim/core/.
from cosim.core.protocol import replaced_on_instance

__all__ = ["failure_type", "include_dir", "kernel_for", "sync_back"]

def _engine() -> Any:
    try:
        from . import _engine as eng
    except ImportError:  # a build without the compiled module: every block runs in Python
        return None
    return eng


def _c(x: Any) -> np.ndarray:
    """A float64 C-contiguous copy-free view (or copy) of a block's array."""
    return np.ascontiguousarray(x, dtype=float)


def _diag_gains(K: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(a, b) if K == [diag(a) diag(b)] exactly (the PD blocks' gain matrix), else None."""
    if K.shape != (n, 2 * n):
        return None
    a, b = np.diag(K[:, :n]).copy(), np.diag(K[:, n:]).copy()
    if not np.array_equal(K, np.hstack([np.diag(a), np.diag(b)])) or np.any(a == 0.0) or \
            np.any(b == 0.0):
        return None
    return a, b


def _joint_sines(blk: Any, eng: Any) -> Any:
    return eng.joint_sines(_c(blk._w3), _c(blk._phi3), _c(blk._coef3).reshape(-1), _c(blk._off),
                           _c(blk._A), _c(blk._Aw), _c(blk._Aw2), _c(blk._w), _c(blk._phi),
                           float(blk._ramp), blk.name)


def _quintic(blk: Any, eng: Any) -> Any:
    return eng.quintic_waypoints(_c(blk._t), _c(blk._T), _c(np.stack(blk._p)),
                                 _c(np.stack(blk._dp)), int(blk.dof), blk.name)


def _ellipse(blk: Any, eng: Any) -> Any:
    N, n = int(blk._N), int(blk.dof)
    if blk._D.shape != (N, 6, 3 * n):
        return None
    return eng.ellipse(_c(blk._D).reshape(-1), N, n, float(blk._period), float(blk._h),
                       blk.name)


def _fourier(blk: Any, eng: Any) -> Any:
    n = int(blk.dof)
    m = int(blk._freq2.shape[0])
    if blk._C.shape != (3 * n, m) or blk._phase2.shape != (m,):
        return None
    return eng.fourier(_c(blk._C).reshape(-1), _c(blk._freq2), _c(blk._phase2), _c(blk._q0),
                       blk.name)


def _pd_outer(blk: Any, eng: Any) -> Any:
    gains = _diag_gains(blk._K, blk.dof)
    if gains is None:
        return None
    return eng.pd_outer(gains[0], gains[1], blk.name)


def _inverse_dynamics(blk: Any, eng: Any) -> Any:
    if blk._id != blk.model.inverse_dynamics:
        return None
    return eng.inverse_dynamics(blk.model.description(), blk.name)


def _torque_limit(blk: Any, eng: Any) -> Any:
    lim = _c(blk.limits)
    if not np.array_equal(blk._neg, -lim):
        return None
    return eng.torque_limit(lim, blk.name)


def _pd_gravity(blk: Any, eng: Any) -> Any:
    gains = _diag_gains(blk._K, blk.dof)
    if gains is None or blk._grav != blk.model.gravity_torques:
        return None
    return eng.pd_gravity(blk.model.description(), gains[0], gains[1], blk.name)


def _masses_only(blk: Any) -> bool:
    """The link-mass estimate the kernels implement (not an option added later)."""
    return getattr(blk, "estimate", "masses") == "masses"


def _adaptive_ctc(blk: Any, eng: Any) -> Any:
    # The kernel is the compiled law (native=True); the numpy reference (native=False)
    # rounds differently, so it stays in Python.
    if blk._kernel is None or not _masses_only(blk) or \
            blk.adaptation not in ("gradient", "composite"):
        return None
    gain = blk._gdt if blk._gdt is not None else blk._gmdt
    args: dict[str, Any] = {}
    if blk.adaptation == "composite":
        args = {"sqrt_r": _c(blk._sqrt_r), "p0": _c(np.diag(blk._Pls0)),
                "forgetting_dt": float(blk._fdt), "tracking": bool(blk._tracking)}
    return eng.adaptive_ctc(blk.model.description(), _c(blk.kp), _c(blk.kv), _c(blk._P21),
                            _c(blk._P22), _c(gain).reshape(-1), _c(blk._lo), _c(blk._hi),
                            float(blk._sdt), _c(blk._theta0), int(blk._r), name=blk.name,
                            **args)


def _slotine_li(blk: Any, eng: Any) -> Any:
    if not _masses_only(blk) or blk._mreg != blk.model.mass_regressor:
        return None
    known = bool(blk._known)
    visc, coul = blk.model.friction
    if not (np.array_equal(blk._visc, visc) and np.array_equal(blk._coul, coul) and
            np.array_equal(blk._arm, blk.model.armature)):
        return None
    gdt = None if blk._gdt is None else _c(blk._gdt)
    gmdt = None if blk._gmdt is None else _c(blk._gmdt).reshape(-1)
    return eng.slotine_li(blk.model.description(), _c(blk.Lambda), _c(blk._KD2),
                          _c(blk._G).reshape(-1), _c(blk._theta0), gdt, gmdt, _c(blk._lo),
                          _c(blk._hi), float(blk._sdt), known, int(blk._r), blk.name)


def _unit_delay(blk: Any, eng: Any) -> Any:
    return eng.unit_delay(_c(blk._initial), blk.name)


def _constant(blk: Any, eng: Any) -> Any:
    return eng.constant(_c(blk._out["y"]), blk.name)


def _native_block(blk: Any, eng: Any) -> Any:
    return blk.kernel


def _makers() -> dict[type, Callable[[Any, Any], Any]]:
    import controllers as ctl

    from .library import Constant, UnitDelay
    from .native_block import NativeBlock

    return {
        ctl.JointSines: _joint_sines,
        ctl.QuinticWaypoints: _quintic,
        ctl.EllipseTrajectory: _ellipse,
        ctl.FourierTrajectory: _fourier,
        ctl.PDOuterLoop: _pd_outer,
        ctl.InverseDynamicsInnerLoop: _inverse_dynamics,
        ctl.TorqueLimit: _torque_limit,
        ctl.PDGravity: _pd_gravity,
        ctl.AdaptiveCTC: _adaptive_ctc,
        ctl.SlotineLi: _slotine_li,
        UnitDelay: _unit_delay,
        Constant: _constant,
        NativeBlock: _native_block,
    }


_MAKERS: dict[type, Callable[[Any, Any], Any]] | None = None


def kernel_for(block: Any, period: float) -> Any:
    """The native kernel of `block` in its current configuration, or None (the engine then
    calls the block back in Python). `period` is the block's sample period in seconds as
    the master runs it (bind_step's argument; the shipped controllers fold their own
    sample_time into their gains at construction)."""
    global _MAKERS
    eng = _engine()
    if eng is None:
        return None
    if _MAKERS is None:
        _MAKERS = _makers()
    maker = _MAKERS.get(type(block))  # the exact class: a subclass may change anything
    if maker is None:
        return None
    if replaced_on_instance(block):
        return None  # the instance no longer behaves as its class
    try:
        return maker(block, eng)
    except AttributeError:  # an attribute the kernel reads is gone: a changed block
        return None


def sync_back(block: Any, kernel: Any) -> None:
    """After a native run, give `block` the observable state the Python master would have
    left: AdaptiveCTC's estimates and least-squares gain, SlotineLi's estimates and s,
    UnitDelay's state. Stateless blocks need nothing."""
    kind = getattr(kernel, "kind", None)
    if kind == "adaptive_ctc":
        state = kernel.state()
        block._kernel.set_state(state[0], state[2] if len(state) > 2 else None)
        block._t_cache = float(state[1][0])
    elif kind == "slotine_li":
        theta, v2, t = kernel.state()
        block._theta[:] = theta
        block._v2[:] = v2
        block._t_cache = float(t[0])
    elif kind == "unit_delay":
        block._state[:] = kernel.state()[0]


def failure_type(kernel: Any) -> str:
    """The exception type name the Python side raises for a failure of `kernel`, for the
    engine's message ("run stopped at t = ... (step k): ValueError: <last_error>"): a built-in
    kernel's message is its block's ValueError; a user kernel's (NativeBlock) comes out of
    Kernel.outputs / update as RuntimeError."""
    return "RuntimeError" if str(getattr(kernel, "kind", "")).startswith("user:") else \
        "ValueError"


def include_dir() -> Path:
    """The folder of the installed soacosim_kernel.h (the user kernel ABI)."""
    package = Path(__file__).resolve().parent.parent  # cosim/
    candidates = [package / "include"]
    candidates += [Path(p) / "include" for p in getattr(sys.modules["cosim"], "__path__", [])]
    candidates.append(package.parent / "controllers" / "cpp")  # a source checkout
    for folder in candidates:
        if (folder / "soacosim_kernel.h").is_file():
            return folder
    raise FileNotFoundError("soacosim_kernel.h is not installed (pip install . installs it "
                            "into cosim/include)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim.native_kernels",
                                 description="Native block kernels of soacosim.")
    ap.add_argument("--include", action="store_true",
                    help="print the folder of the installed C header soacosim_kernel.h")
    args = ap.parse_args(argv)
    if args.include:
        print(include_dir())
        return 0
    ap.print_help()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
