"""The native kernels of the shipped blocks (controllers/cpp/kernels.cpp, issue 13) against
the Python blocks they reproduce, and the user kernel interface (cosim.NativeBlock).

Each kernel is driven as the native engine drives it (reset, outputs with the port masks the
schedule uses, update) on seeded random inputs next to its Python block as the Python master
drives it (validate_inputs off); the two must agree to 1e-12 relative (the issue's bound) and,
on the machine the suite runs on, bit for bit: the kernels repeat the blocks' operations in
order, numpy's BLAS dot products included."""

from __future__ import annotations

import math
import os
import shlex
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest

import controllers as ctl
import cosim
from cosim import Constant, Diagram, Master, NativeBlock, UnitDelay
from cosim.block import Port
from cosim.native_kernels import failure_type, include_dir, kernel_for, sync_back
from cosim.scenario import build_diagram, load, shipped
from plant import Robot

ROOT = Path(__file__).resolve().parent.parent
eng = pytest.importorskip("cosim.core._engine")

ROBOT = Robot.irb6620()
MODEL = ROBOT.scaled(1.5)
N = ROBOT.dof
M_NOM = MODEL.masses


def _rel_err(x: np.ndarray, y: np.ndarray) -> float:
    """Largest |x - y| / |y| (NaN where the other is NaN, and the same infinity, count as
    equal)."""
    both_nan = (np.isnan(x) & np.isnan(y)) | (np.isinf(x) & (x == y))
    if np.any(np.isnan(x) != np.isnan(y)):
        return math.inf
    d = np.abs(np.where(both_nan, 0.0, x - y))
    if np.any(d[~np.isfinite(d)]):
        return math.inf
    scale = np.maximum(np.abs(np.where(both_nan, 1.0, y)), np.finfo(float).tiny)
    return float(np.max(d / scale, initial=0.0))


def _masks(block: object) -> list[int]:
    """Every ports mask the schedule can use: all ports, and each port alone."""
    k = len(block.output_ports)  # type: ignore[attr-defined]
    return [(1 << k) - 1] + ([1 << j for j in range(k)] if k > 1 else [])


def _drive(block: object, inputs: Callable[[int], list[np.ndarray]], steps: int = 300,
           period: float = 1e-3, t0: float = 0.0) -> tuple[float, int, object]:
    """Run block and kernel side by side; (worst relative error, mismatching bits, kernel)."""
    block.validate_inputs = False  # type: ignore[attr-defined]  # as the master sets it
    kernel = kernel_for(block, period)
    assert kernel is not None, f"no kernel for {type(block).__name__}"
    block.reset(t0)  # type: ignore[attr-defined]
    kernel.reset(t0)
    ports = block.output_ports  # type: ignore[attr-defined]
    outs = [np.full(p.width, -1.0) for p in ports]
    worst, differ = 0.0, 0
    for s in range(steps):
        t = t0 + s * period
        x = inputs(s)
        named = {p.name: v for p, v in zip(block.input_ports, x, strict=True)}  # type: ignore
        py = {k: v.copy() for k, v in block.outputs(t, named).items()}  # type: ignore
        for mask in _masks(block)[::-1]:  # single ports first, then all of them
            kernel.outputs(t, x, outs, mask)
            for j, p in enumerate(ports):
                if mask >> j & 1:
                    worst = max(worst, _rel_err(outs[j], py[p.name]))
                    differ += not np.array_equal(outs[j], py[p.name], equal_nan=True)
        block.update(t, named)  # type: ignore[attr-defined]
        kernel.update(t, x)
    return worst, differ, kernel


def _uniform(seed: int, count: int, scale: np.ndarray | float = 1.0
             ) -> Callable[[int], list[np.ndarray]]:
    """`count` inputs uniform in [-scale, scale] per step."""
    rng = np.random.default_rng(seed)
    return lambda s: [rng.uniform(-1.0, 1.0, N) * scale for _ in range(count)]


def _tracking(seed: int, count: int) -> Callable[[int], list[np.ndarray]]:
    """q_d, qd_d, qdd_d, q, qd (and qdd): a reference and a state near it, both random."""
    rng = np.random.default_rng(seed)

    def gen(s: int) -> list[np.ndarray]:
        q_d = rng.uniform(-1.0, 1.0, N)
        qd_d = rng.uniform(-1.5, 1.5, N)
        out = [q_d, qd_d, rng.uniform(-3.0, 3.0, N), q_d + rng.normal(0.0, 0.05, N),
               qd_d + rng.normal(0.0, 0.1, N)]
        if count == 6:
            out.append(rng.uniform(-3.0, 3.0, N))
        return out
    return gen


def _actc(**kw: object) -> ctl.AdaptiveCTC:
    gamma = kw.pop("gamma", ctl.AdaptiveCTC.gamma_scaled(M_NOM, 5.0))
    return ctl.AdaptiveCTC(MODEL, 100.0, 20.0, gamma, m_min=0.1 * M_NOM, m_max=3.0 * M_NOM,
                           **kw)  # type: ignore[arg-type]


def _slotine(**kw: object) -> ctl.SlotineLi:
    gamma = kw.pop("gamma", ctl.AdaptiveCTC.gamma_scaled(M_NOM, 5.0))
    kd = 5.0 * np.diag(MODEL.mass_matrix(np.zeros(N)))
    return ctl.SlotineLi(MODEL, 5.0, kd, gamma, m_min=0.1 * M_NOM, m_max=3.0 * M_NOM,
                         **kw)  # type: ignore[arg-type]


def _friction_model() -> Robot:
    return MODEL._replace(viscous=np.linspace(1.0, 6.0, N), coulomb=np.linspace(2.0, 0.5, N),
                          armature=np.full(N, 0.3))


def _payload_model() -> Robot:
    return MODEL.with_payload(40.0, (0.0, 0.0, 0.1), np.diag([0.5, 0.5, 0.3]))


NO_INPUTS: Callable[[int], list[np.ndarray]] = lambda s: []  # noqa: E731


def _fourier(harmonics: int, seed: int) -> ctl.FourierTrajectory:
    """Random coefficients (velocity amplitudes up to 0.5 rad/s per harmonic), q0 != 0."""
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-0.5, 0.5, (2, N, harmonics))
    return ctl.FourierTrajectory(a, b, 2.0 * math.pi / 2.7, np.linspace(-0.4, 0.6, N))

CASES: dict[str, tuple[Callable[[], object], Callable[[int], list[np.ndarray]], float]] = {
    # name: (block factory, inputs per step, period)
    "sines": (ctl.JointSines.irb6620_default, NO_INPUTS, 1e-3),
    "sines_ramp": (lambda: ctl.JointSines.irb6620_default(ramp=0.15), NO_INPUTS, 1e-3),
    "sines_phase": (lambda: ctl.JointSines([0.3] * 6, [0.5, 1, 1.5, 2, 2.5, 3],
                                           phase=np.linspace(0, 3, 6), offset=0.1),
                    NO_INPUTS, 7e-3),
    "quintic": (lambda: ctl.QuinticWaypoints([0.0, 0.1, 0.25, 0.31],
                                             [np.zeros(N), np.ones(N), -0.3 * np.ones(N),
                                              np.linspace(-1, 1, N)]),
                NO_INPUTS, 1.1e-3),
    "ellipse": (lambda: ctl.EllipseTrajectory.irb6620_default(ROBOT), NO_INPUTS, 13.7e-3),
    # 2L = 2, 6, 10 and 14 terms per row: numpy's row dot product with and without its
    # scalar tail (dot_row)
    "fourier_one": (lambda: ctl.FourierTrajectory(np.linspace(0.1, 0.6, N), np.zeros(N), 3.0),
                    NO_INPUTS, 1e-3),
    # from 4 harmonics on, rows 16 and 17 are not bit-identical (docs/native-kernels.md)
    "fourier": (lambda: _fourier(5, 40), NO_INPUTS, 9.1e-3),
    "fourier_3": (lambda: _fourier(3, 41), NO_INPUTS, 1e-3),
    "fourier_7": (lambda: _fourier(7, 42), NO_INPUTS, 4.3e-3),
    "pd_outer": (lambda: ctl.PDOuterLoop(np.linspace(50, 400, N), np.linspace(10, 40, N)),
                 _tracking(1, 5), 1e-3),
    "inverse_dynamics": (lambda: ctl.InverseDynamicsInnerLoop(MODEL),
                         _uniform(2, 3), 1e-3),
    "inverse_dynamics_friction": (lambda: ctl.InverseDynamicsInnerLoop(_friction_model()),
                                  _uniform(3, 3), 1e-3),
    "torque_limit": (lambda: ctl.TorqueLimit.for_robot(ROBOT),
                     _uniform(4, 1, 1.5 * ROBOT.joint_limits.torque), 1e-3),
    "pd_gravity": (lambda: ctl.PDGravity(MODEL, 100.0, 20.0),
                   _uniform(5, 4, 0.8), 1e-3),
    "actc_gradient": (_actc, _tracking(6, 6), 1e-3),
    "actc_composite": (lambda: _actc(adaptation="composite", gamma=0.0), _tracking(7, 6), 1e-3),
    "actc_composite_gradient": (lambda: _actc(adaptation="composite"), _tracking(8, 6), 1e-3),
    "actc_sigma_matrix_gamma": (lambda: _actc(sigma=0.5, gamma=np.diag(5.0 * M_NOM ** 2)),
                                _tracking(9, 6), 1e-3),
    "actc_payload": (lambda: ctl.AdaptiveCTC(
        _payload_model(), 100.0, 20.0, 2.0, m_min=0.1 * _payload_model().mass_parameters,
        m_max=3.0 * _payload_model().mass_parameters, adapt_payload=True),
        _tracking(10, 6), 1e-3),
    "slotine": (_slotine, _tracking(11, 5), 1e-3),
    "slotine_sigma": (lambda: _slotine(sigma=0.5), _tracking(12, 5), 1e-3),
    "slotine_matrix_gamma": (lambda: _slotine(gamma=np.diag(5.0 * M_NOM ** 2)),
                             _tracking(13, 5), 1e-3),
    "slotine_friction": (lambda: ctl.SlotineLi(_friction_model(), 5.0, 300.0, 2.0,
                                               m_min=0.1 * M_NOM, m_max=3.0 * M_NOM),
                         _tracking(14, 5), 1e-3),
    "unit_delay": (lambda: UnitDelay(N, initial=np.arange(N, dtype=float)),
                   _uniform(15, 1), 1e-3),
    "constant": (lambda: Constant([1.0, -2.0, 3.5]), NO_INPUTS, 1e-3),
}


# Blocks whose Python arithmetic is elementwise only (no BLAS dot product, whose summation
# order depends on the CPU's kernel): their kernels repeat it bit for bit on every CPU.
ELEMENTWISE = {"sines", "sines_ramp", "sines_phase", "quintic", "ellipse", "pd_outer",
               "torque_limit", "unit_delay", "constant"}


@pytest.mark.parametrize("case", list(CASES))
def test_kernel_equals_python_block(case):
    make, inputs, period = CASES[case]
    worst, differ, _ = _drive(make(), inputs, period=period)
    # The bound. Where a block calls numpy's dot products the kernels repeat
    # OpenBLAS's Haswell summation order, bit-identical on such a CPU (`differ` counts the
    # outputs that are not); another CPU (AMD Zen) picks another BLAS kernel and differs in
    # the last bits, within the bound. The elementwise blocks may not differ anywhere.
    assert worst <= 1e-12, f"{case}: relative difference {worst:.3g} ({differ} not bit-identical)"
    if case in ELEMENTWISE:
        assert differ == 0, f"{case}: {differ} outputs not bit-identical"


def test_kernels_reset_to_the_initial_state():
    """A second pass after reset repeats the first exactly (estimates, gain, delay state)."""
    for case in ("actc_composite_gradient", "slotine", "unit_delay"):
        make, inputs, _ = CASES[case]
        blk = make()
        k = kernel_for(blk, 1e-3)
        x_seq = [inputs(s) for s in range(50)]
        runs = []
        for _ in range(2):
            k.reset(0.0)
            outs = [np.zeros(p.width) for p in blk.output_ports]
            rows = []
            for s, x in enumerate(x_seq):
                k.outputs(s * 1e-3, x, outs)
                rows.append(np.concatenate(outs))
                k.update(s * 1e-3, x)
            runs.append(np.array(rows))
        assert np.array_equal(runs[0], runs[1]), case
        assert not np.array_equal(runs[0][0], runs[0][-1]), case


def test_update_without_outputs_at_that_instant():
    """update(t) not preceded by outputs(t) evaluates the instant itself, as the block does."""
    for case in ("actc_composite_gradient", "slotine"):
        make, inputs, _ = CASES[case]
        blk, x_seq = make(), [inputs(s) for s in range(40)]
        blk.validate_inputs = False
        k = kernel_for(blk, 1e-3)
        blk.reset(0.0)
        k.reset(0.0)
        outs = [np.zeros(p.width) for p in blk.output_ports]
        for s, x in enumerate(x_seq):
            named = {p.name: v for p, v in zip(blk.input_ports, x, strict=True)}
            if s % 3 == 0:
                blk.outputs(s * 1e-3, named)
                k.outputs(s * 1e-3, x, outs)
            blk.update(s * 1e-3, named)
            k.update(s * 1e-3, x)
        x = x_seq[-1]
        py = blk.outputs(1.0, {p.name: v for p, v in zip(blk.input_ports, x, strict=True)})
        k.outputs(1.0, x, outs)
        for j, p in enumerate(blk.output_ports):
            assert _rel_err(outs[j], py[p.name]) <= 1e-12, (case, p.name)


def test_nan_propagates_as_in_numpy():
    """A NaN or inf in the reference reaches the outputs as numpy's dot product spreads it
    (0 * inf = NaN in the other rows), so the NaN stop names the same signals."""
    cases = {
        "pd_outer": (ctl.PDOuterLoop(100.0, 20.0, dof=N), 5, 0),
        "pd_gravity": (ctl.PDGravity(MODEL, 100.0, 20.0), 4, 1),
        "torque_limit": (ctl.TorqueLimit.for_robot(ROBOT), 1, 0),
    }
    for name, (blk, count, port) in cases.items():
        blk.validate_inputs = False
        k = kernel_for(blk, 1e-3)
        for bad in (math.nan, math.inf, -math.inf):
            x = [np.linspace(-0.5, 0.5, N) for _ in range(count)]
            x[port][2] = bad
            py = blk.outputs(0.0, {p.name: v for p, v in zip(blk.input_ports, x, strict=True)})
            outs = [np.zeros(p.width) for p in blk.output_ports]
            k.outputs(0.0, x, outs)
            for j, p in enumerate(blk.output_ports):  # the same NaN/inf pattern
                assert _rel_err(outs[j], py[p.name]) <= 1e-12, (name, bad, p.name)


@pytest.mark.parametrize("case,port", [("inverse_dynamics", 0), ("inverse_dynamics", 2),
                                       ("pd_gravity", 2), ("actc_gradient", 0),
                                       ("actc_gradient", 4), ("slotine", 3)])
def test_failure_gives_the_block_message_not_a_crash(case, port):
    """A non-finite input where the block raises: the kernel returns nonzero and last_error
    carries the block's ValueError message (Kernel.outputs raises it as RuntimeError)."""
    make, inputs, _ = CASES[case]
    blk = make()
    blk.validate_inputs = False
    k = kernel_for(blk, 1e-3)
    blk.reset(0.0)
    k.reset(0.0)
    x = inputs(0)
    x[port][1] = math.nan
    with pytest.raises(ValueError) as py:
        blk.outputs(0.0, {p.name: v for p, v in zip(blk.input_ports, x, strict=True)})
    outs = [np.zeros(p.width) for p in blk.output_ports]
    with pytest.raises(RuntimeError) as nat:
        k.outputs(0.0, x, outs)
    assert str(nat.value) == str(py.value)
    assert "is not finite (nan)" in str(nat.value)
    assert failure_type(k) == type(py.value).__name__


def test_actc_update_failure_names_qdd():
    blk, k = _actc(), None
    blk.validate_inputs = False
    k = kernel_for(blk, 1e-3)
    x = _tracking(20, 6)(0)
    x[5][3] = math.inf
    named = {p.name: v for p, v in zip(blk.input_ports, x, strict=True)}
    blk.outputs(0.0, named)
    k.outputs(0.0, x, [np.zeros(N), np.zeros(N)])
    with pytest.raises(ValueError) as py:
        blk.update(0.0, named)
    with pytest.raises(RuntimeError) as nat:
        k.update(0.0, x)
    assert str(nat.value) == str(py.value) == ("block 'actc': input 'qdd'[3] is not finite "
                                               "(inf)")


def test_kernel_methods_check_counts_and_widths():
    k = kernel_for(ctl.PDOuterLoop(100.0, 20.0, dof=N), 1e-3)
    assert k.kind == "pd_outer"
    assert k.input_widths == [N] * 5 and k.output_widths == [N]
    good = [np.zeros(N) for _ in range(5)]
    with pytest.raises(ValueError, match="has 5 ports, got 4"):
        k.outputs(0.0, good[:4], [np.zeros(N)])
    with pytest.raises(ValueError, match="port width is 6"):
        k.outputs(0.0, good[:4] + [np.zeros(5)], [np.zeros(N)])
    with pytest.raises(ValueError, match="writable C-contiguous"):
        k.outputs(0.0, good, [np.zeros(2 * N)[::2]])
    ro = np.zeros(N)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match=r"outputs\[0\] is a read-only numpy array .* the "
                                         r"kernel writes its values there in place"):
        k.outputs(0.0, good, [ro])
    k.outputs(0.0, [ro] * 5, [np.zeros(N)])  # read-only inputs are fine: only read
    k.outputs(0.0, good, [np.zeros(N)])


class _Sub(ctl.PDOuterLoop):
    pass


def test_kernel_for_returns_none_when_it_cannot_reproduce_the_block():
    assert kernel_for(_Sub(100.0, 20.0, dof=N), 1e-3) is None  # a subclass
    assert kernel_for(_actc(native=False), 1e-3) is None  # the numpy reference
    blk = _actc()
    blk.estimate = "inertial"  # an option the kernel does not implement (issue 14's)
    assert kernel_for(blk, 1e-3) is None
    sl = _slotine()
    sl.estimate = "inertial"
    assert kernel_for(sl, 1e-3) is None
    assert kernel_for(ctl.PayloadAdaptiveCTC(MODEL, 100.0, 20.0), 1e-3) is None
    pd = ctl.PDOuterLoop(100.0, 20.0, dof=N)
    pd.outputs = lambda t, inputs: {}  # a method replaced on the instance
    assert kernel_for(pd, 1e-3) is None
    pd2 = ctl.PDOuterLoop(100.0, 20.0, dof=N)
    pd2._K = pd2._K + 1.0  # not the diagonal gains the kernel implements
    assert kernel_for(pd2, 1e-3) is None
    assert kernel_for(object(), 1e-3) is None
    assert kernel_for(_PyGain(), 1e-3) is None  # a user's Python block


class _PyGain:
    name, sample_time, parameters = "gain", 0.0, {}
    input_ports = (Port("u", 1),)
    output_ports = (Port("y", 1, ("u",)),)


def _configurations() -> list[Path]:
    """One shipped scenario per block configuration: scenarios that differ only in mass
    factors build the same block classes with the same options."""
    seen: dict[str, Path] = {}
    for path in shipped():
        sc = load(path)
        key = repr([sc["robot"], sc["trajectory"]["type"], sc["limits"], sc["master"]["delay"],
                    sorted((k, repr(v)) for k, v in sc["controller"].items()
                           if k != "mass_factor")])
        seen.setdefault(key, path)
    return list(seen.values())


@pytest.mark.parametrize("path", _configurations(), ids=lambda p: p.stem)
def test_every_shipped_controller_block_has_a_kernel(path):
    d, _ = build_diagram(load(path))
    for name, blk in d.blocks.items():
        k = kernel_for(blk, 1e-3)
        if (name == "plant" or isinstance(blk, ctl.PayloadAdaptiveCTC)
                or getattr(blk, "estimate", "masses") == "inertial"):
            # the FMU is the engine's; the payload and full-inertial laws (numpy.linalg) have
            # no kernel (docs/native-kernels.md): those runs are mixed
            assert k is None, name
        else:
            assert k is not None, f"{path.stem}: block {name!r} ({type(blk).__name__})"


def test_sync_back_leaves_the_python_state():
    """After a run of the kernel, the block's estimates, gain and s are the ones a Python run
    leaves."""
    for case in ("actc_composite_gradient", "actc_gradient", "slotine", "unit_delay"):
        make, inputs, _ = CASES[case]
        py_blk, nat_blk = make(), make()
        py_blk.validate_inputs = nat_blk.validate_inputs = False
        k = kernel_for(nat_blk, 1e-3)
        py_blk.reset(0.0)
        nat_blk.reset(0.0)
        k.reset(0.0)
        outs = [np.zeros(p.width) for p in py_blk.output_ports]
        for s in range(100):
            x = inputs(s)
            named = {p.name: v for p, v in zip(py_blk.input_ports, x, strict=True)}
            py_blk.outputs(s * 1e-3, named)
            py_blk.update(s * 1e-3, named)
            k.outputs(s * 1e-3, x, outs)
            k.update(s * 1e-3, x)
        sync_back(nat_blk, k)
        if isinstance(py_blk, UnitDelay):
            assert np.array_equal(py_blk._state, nat_blk._state)
            continue
        assert not np.array_equal(py_blk.estimates, make().estimates), case  # they moved
        assert _rel_err(nat_blk.estimates, py_blk.estimates) <= 1e-12, case
        if isinstance(py_blk, ctl.AdaptiveCTC) and py_blk.gain is not None:
            assert _rel_err(nat_blk.gain, py_blk.gain) <= 1e-12, case
        if isinstance(py_blk, ctl.SlotineLi):
            assert _rel_err(nat_blk.s, py_blk.s) <= 1e-12, case
        assert nat_blk._t_cache == py_blk._t_cache


# ---------------------------------------------------------------- user kernels
EXAMPLE = ROOT / "docs" / "examples" / "pd_kernel.cpp"


def _doc_build_command() -> str:
    """The build command of docs/native-kernels.md, exactly as documented."""
    text = (ROOT / "docs" / "native-kernels.md").read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("c++ ")]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.fixture(scope="module")
def pd_library(tmp_path_factory):
    """The example kernel built with the documented command, run where the example sits as in
    the repository root, `python` being this interpreter's."""
    work = tmp_path_factory.mktemp("user_kernel")
    (work / "docs" / "examples").mkdir(parents=True)
    (work / "docs" / "examples" / EXAMPLE.name).write_text(EXAMPLE.read_text())
    env = {**os.environ,
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    proc = subprocess.run(["bash", "-c", _doc_build_command()], cwd=work, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lib = work / "pd_kernel.so"
    assert lib.is_file()
    return lib


def test_include_folder_holds_the_header():
    assert (include_dir() / "soacosim_kernel.h").is_file()
    out = subprocess.run([sys.executable, "-m", "cosim.native_kernels", "--include"],
                         capture_output=True, text=True, check=True).stdout.strip()
    assert (Path(out) / "soacosim_kernel.h").is_file()
    header = (Path(out) / "soacosim_kernel.h").read_text()
    assert "SOACOSIM_KERNEL_ABI 1" in header
    assert shlex.split(_doc_build_command())[0] == "c++"


def _pd_ports() -> dict[str, object]:
    return {"inputs": [("q_d", N), ("qd_d", N), ("q", N), ("qd", N)], "outputs": [("tau", N)]}


def test_user_kernel_through_kernel_methods(pd_library):
    kp, kv = np.linspace(10, 60, N), np.linspace(1, 6, N)
    blk = NativeBlock("pd", pd_library, params=[*kp, *kv], **_pd_ports())
    k = kernel_for(blk, 1e-3)
    assert k is blk.kernel and k.kind == "user:pd_kernel.so"
    assert failure_type(k) == "RuntimeError"
    assert k.input_widths is None and not k.has_update  # not a built-in; no state
    rng = np.random.default_rng(30)
    tau = np.zeros(N)
    k.reset(0.0)
    for s in range(200):
        x = [rng.uniform(-1, 1, N) for _ in range(4)]
        k.outputs(s * 1e-3, x, [tau], 1)
        expect = kp * (x[0] - x[2]) + kv * (x[1] - x[3])
        assert _rel_err(tau, expect) <= 1e-12
        k.update(s * 1e-3, x)
    x[2][4] = math.nan
    with pytest.raises(RuntimeError, match="joint 5: measured state is not finite"):
        k.outputs(0.5, x, [tau], 1)


class _Gravity:
    """tau = tau_pd + g(q) (a Python block beside the user kernel)."""

    name, sample_time, parameters = "gravity", 0.0, {}

    def __init__(self, model: Robot) -> None:
        self.input_ports = (Port("tau_pd", N), Port("q", N))
        self.output_ports = (Port("tau", N, ("tau_pd", "q")),)
        self._model, self._out = model, {"tau": np.zeros(N)}

    def reset(self, t0: float) -> None:
        pass

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        np.add(inputs["tau_pd"], self._model.gravity_torques(inputs["q"]), out=self._out["tau"])
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        pass


def _pd_diagram(pd: object, plant_start: np.ndarray | None = None) -> Diagram:
    import fmu
    from cosim.fmu_block import FMUBlock
    from cosim.scenario import fmu_parameters

    traj = ctl.JointSines.irb6620_default()
    q0, qd0, _ = traj.evaluate(0.0)
    params = fmu_parameters(ROBOT)
    params.update(q0=q0 if plant_start is None else plant_start, qd0=qd0)
    d = Diagram()
    d.add(traj, FMUBlock(fmu.default_fmu(), name="plant", inputs=("tau",), parameters=params),
          pd, _Gravity(ROBOT))
    d.connect("traj.q_d", "pd.q_d")
    d.connect("traj.qd_d", "pd.qd_d")
    d.connect("plant.q", "pd.q", "gravity.q")
    d.connect("plant.qd", "pd.qd")
    d.connect("pd.tau", "gravity.tau_pd")
    d.connect("gravity.tau", "plant.tau")
    return d


def test_user_kernel_in_a_diagram_under_the_python_master(pd_library):
    """The example kernel as a NativeBlock runs in a closed loop with the plant FMU and a
    Python block, and its log equals the same law as the shipped Python block (PDGravity of a
    model without gravity is exactly K_p e + K_v e')."""
    m_ii = np.diag(ROBOT.mass_matrix(ctl.JointSines.irb6620_default().evaluate(0.0)[0]))
    kp, kv = 100.0 * m_ii, 20.0 * m_ii
    native = NativeBlock("pd", pd_library, params=[*kp, *kv], **_pd_ports())
    python = ctl.PDGravity(ROBOT._replace(gravity=np.zeros(3)), kp, kv, name="pd")
    res_n = Master(_pd_diagram(native), 1e-3).run(0.5)
    res_p = Master(_pd_diagram(python), 1e-3).run(0.5)
    for sig in ("plant.q", "plant.qd", "pd.tau", "gravity.tau"):
        assert _rel_err(res_n[sig], res_p[sig]) <= 1e-12, sig
    e = res_n["traj.q_d"] - res_n["plant.q"]
    # it tracks (a 10 rad/s loop on sines of up to 1.5 rad/s): the kernel drives the plant
    assert np.max(np.abs(e)) < 0.15 and np.max(np.abs(res_n["pd.tau"])) > 10.0


class _Source:
    """Zeros, then NaN on joint 3 from t = 5 ms."""

    name, sample_time, parameters, input_ports = "state", 0.0, {}, ()
    output_ports = (Port("y", N),)

    def reset(self, t0: float) -> None:
        pass

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        y = np.zeros(N)
        y[2] = math.nan if t >= 0.005 else 0.0
        return {"y": y}

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        pass


def test_user_kernel_failure_stops_the_run_with_its_message(pd_library):
    kp = np.full(N, 10.0)
    blk = NativeBlock("pd", pd_library, params=[*kp, *kp], **_pd_ports())
    d = Diagram()
    d.add(Constant(np.zeros(N), name="ref"), _Source(), blk)
    d.connect("ref.y", "pd.q_d", "pd.qd_d", "pd.qd")
    d.connect("state.y", "pd.q")
    with pytest.raises(cosim.SimulationError,
                       match="joint 3: measured state is not finite at t = 0.005 s") as err:
        Master(d, 1e-3).run(0.01)
    assert err.value.result.time[-1] == pytest.approx(0.005)


SILENT_KERNEL = r"""
#include "soacosim_kernel.h"
#include <stdlib.h>
/* y = u until t >= 3 ms, then a failure whose last_error is an empty text */
static int reset(void* s, double t0) { (void)s; (void)t0; return 0; }
static int outputs(void* s, double t, const double* const* in, double* const* out,
                   uint64_t ports) {
  (void)s; (void)ports;
  if (t >= 0.003) return 1;
  out[0][0] = in[0][0];
  return 0;
}
static const char* last_error(void* s) { (void)s; return ""; }
static void destroy(void* s) { free(s); }
int soacosim_kernel_create(const double* p, size_t n, soacosim_kernel* k, char* e, size_t m) {
  (void)p; (void)n; (void)e; (void)m;
  k->abi = SOACOSIM_KERNEL_ABI;
  k->self = malloc(1);
  k->reset = reset;
  k->outputs = outputs;
  k->update = NULL;
  k->last_error = last_error;
  k->destroy = destroy;
  return 0;
}
"""


def test_a_failure_without_a_message_names_block_and_kernel(tmp_path):
    """A kernel whose last_error is empty: both engines name the block, the kernel and the
    call instead of showing an empty message."""
    src = tmp_path / "silent.c"
    src.write_text(SILENT_KERNEL)
    lib = tmp_path / "silent.so"
    subprocess.run(["cc", "-O1", "-shared", "-fPIC", f"-I{include_dir()}", str(src), "-o",
                    str(lib)], check=True, timeout=120)
    expect = ("run stopped at t = 0.003 s (step 3): RuntimeError: block 'quiet': kernel "
              "'user:silent.so' failed in outputs() and gave no message (last_error "
              "returned an empty text)")
    messages = {}
    for engine in ("native", "python"):
        d = Diagram()
        d.add(Constant([1.0], name="ref"),
              NativeBlock("quiet", lib, inputs=[("u", 1)], outputs=[("y", 1)]))
        d.connect("ref.y", "quiet.u")
        with pytest.raises(cosim.SimulationError) as err:
            Master(d, 1e-3, engine=engine).run(0.01)
        messages[engine] = (str(err.value), err.value.result.time.tolist())
    assert messages["native"] == messages["python"]
    assert messages["native"][0] == expect


def test_native_block_refuses_bad_libraries_and_params(pd_library, tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        NativeBlock("pd", tmp_path / "missing.so", **_pd_ports())
    not_lib = tmp_path / "not_a_library.so"
    not_lib.write_text("plain text")
    with pytest.raises(ValueError, match="cannot load kernel library"):
        NativeBlock("pd", not_lib, **_pd_ports())
    with pytest.raises(ValueError, match="has no symbol 'nope'"):
        NativeBlock("pd", pd_library, symbol="nope", **_pd_ports())
    with pytest.raises(ValueError, match=r"refused its parameters: pd_kernel: params are"):
        NativeBlock("pd", pd_library, params=[1.0, 2.0, 3.0], **_pd_ports())
    with pytest.raises(ValueError, match="depends on unknown inputs"):
        NativeBlock("pd", pd_library, inputs=[("q", N)], outputs=[("tau", N, ("x",))])
    with pytest.raises(ValueError, match="params must be finite"):
        NativeBlock("pd", pd_library, params=[math.nan, 1.0], **_pd_ports())


# ---------------------------------------------------------------- closed loop
class _KernelBlock:
    """A block that runs `kernel` through its Python methods, as NativeBlock does: the
    kernels in a closed loop with the plant FMU under the Python master."""

    def __init__(self, block: object, kernel: object) -> None:
        self.name = block.name  # type: ignore[attr-defined]
        self.input_ports = block.input_ports  # type: ignore[attr-defined]
        self.output_ports = block.output_ports  # type: ignore[attr-defined]
        self.sample_time = block.sample_time  # type: ignore[attr-defined]
        self.parameters = {}
        self.kernel = kernel
        self._out = {p.name: np.zeros(p.width) for p in self.output_ports}
        self._outs = list(self._out.values())

    def reset(self, t0: float) -> None:
        self.kernel.reset(t0)

    def outputs(self, t: float, inputs: Mapping[str, np.ndarray]) -> Mapping[str, np.ndarray]:
        self.kernel.outputs(t, [inputs[p.name] for p in self.input_ports], self._outs)
        return self._out

    def update(self, t: float, inputs: Mapping[str, np.ndarray]) -> None:
        self.kernel.update(t, [inputs[p.name] for p in self.input_ports])


@pytest.mark.parametrize("scenario", ["joint_ctc_x1.5", "joint_actc-recommended_x1.5",
                                      "joint_actc_x2", "ellipse_slotine-li_x1.5",
                                      "joint_pd_x1", "ellipse_ctc_x2"])
def test_shipped_scenario_with_kernels_equals_the_python_blocks(scenario):
    """Every controller block of a shipped scenario replaced by its kernel: the whole log
    (0.3 s, the FMU plant in the loop) is bit-identical to the Python blocks', and
    sync_back leaves the same estimates."""
    path = next(p for p in shipped() if p.stem == scenario)
    sc = load(path)
    d_py, ctx = build_diagram(sc)
    d_nat, _ = build_diagram(sc)
    kernels = {}
    for name, blk in list(d_nat.blocks.items()):
        k = kernel_for(blk, 1e-3)
        if k is not None:
            kernels[name] = (blk, k)
            d_nat.blocks[name] = _KernelBlock(blk, k)
    assert kernels, scenario
    step = sc["master"]["step"]
    res_py = Master(d_py, step, log=ctx["log"]).run(0.3)
    res_nat = Master(d_nat, step, log=ctx["log"]).run(0.3)
    assert list(res_py.signals) == list(res_nat.signals)
    assert np.array_equal(res_py.time, res_nat.time) and res_py.time.size == 301
    for sig in res_py.signals:
        assert np.array_equal(res_py[sig], res_nat[sig]), (scenario, sig)
    for name, (blk, k) in kernels.items():
        sync_back(blk, k)
        if hasattr(blk, "estimates"):
            assert np.array_equal(blk.estimates, d_py.blocks[name].estimates), name
