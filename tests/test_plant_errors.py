"""Bad input raises ValueError that names the bad field (and the link or joint)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from plant import Robot

ROBOT = Robot.irb6620()
N = ROBOT.dof
GOOD = np.full(N, 0.1)
F_TIP = np.ones(6)

# (method, positional arguments by name); f_tip is tested separately.
QUERIES = {
    "inverse_dynamics": ("q", "qd", "qdd"),
    "forward_dynamics": ("q", "qd", "tau"),
    "mass_matrix": ("q",),
    "bias_forces": ("q", "qd"),
    "gravity_torques": ("q",),
    "jacobian": ("q",),
    "tip_pose": ("q",),
    "forward_kinematics": ("q",),
    "tip_twist": ("q", "qd"),
    "mass_regressor": ("q", "qd", "qdd"),
    "regressor": ("q", "qd", "qdd"),
    "energy": ("q", "qd"),
}
CASES = [(method, i, name) for method, names in QUERIES.items() for i, name in enumerate(names)]


def call(method: str, bad_index: int, bad_value):
    args = [GOOD.copy() for _ in QUERIES[method]]
    args[bad_index] = bad_value
    return getattr(ROBOT, method)(*args)


@pytest.mark.parametrize(("method", "index", "name"), CASES)
@pytest.mark.parametrize("bad", [np.zeros(N - 1), np.zeros(N + 1), np.zeros((N, 1)),
                                 np.zeros((2, N)), np.float64(0.0)])
def test_wrong_shape(method, index, name, bad):
    with pytest.raises(ValueError, match=rf"^{name} must have shape \({N},\), got"):
        call(method, index, bad)


@pytest.mark.parametrize(("method", "index", "name"), CASES)
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_not_finite(method, index, name, value):
    bad = GOOD.copy()
    bad[3] = value
    with pytest.raises(ValueError, match=rf"^{name}\[3\] is not finite"):
        call(method, index, bad)


@pytest.mark.parametrize(("method", "index", "name"), CASES)
def test_not_numeric(method, index, name):
    with pytest.raises(ValueError, match=rf"^{name}: not convertible to a float array"):
        call(method, index, ["a"] * N)


def test_lists_and_ints_are_accepted():
    q = [0, 1, 0, 1, 0, 1]
    np.testing.assert_array_equal(ROBOT.mass_matrix(q), ROBOT.mass_matrix(np.array(q, float)))
    # Non-contiguous and float32 views are converted, not misread.
    wide = np.zeros((N, 2))
    wide[:, 0] = np.arange(N) * 0.1
    np.testing.assert_array_equal(ROBOT.tip_pose(wide[:, 0]), ROBOT.tip_pose(np.arange(N) * 0.1))
    np.testing.assert_allclose(ROBOT.tip_pose(np.float32(0.5) * np.ones(N, np.float32)),
                               ROBOT.tip_pose(np.full(N, 0.5)), rtol=1e-7)


@pytest.mark.parametrize("method", ["inverse_dynamics", "forward_dynamics"])
def test_bad_f_tip(method):
    fn = getattr(ROBOT, method)
    with pytest.raises(ValueError, match=r"^f_tip must have shape \(6,\)"):
        fn(GOOD, GOOD, GOOD, np.ones(5))
    bad = F_TIP.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match=r"^f_tip\[4\] is not finite"):
        fn(GOOD, GOOD, GOOD, bad)


def test_bad_out():
    with pytest.raises(ValueError, match="out has the wrong shape"):
        ROBOT.mass_matrix(GOOD, out=np.empty((N, N + 1)))
    with pytest.raises(ValueError, match="out must be a writable C-contiguous float64"):
        ROBOT.mass_matrix(GOOD, out=np.empty((N, N), np.float32))
    with pytest.raises(ValueError, match="out must be a writable C-contiguous float64"):
        ROBOT.mass_matrix(GOOD, out=np.empty((N, 2 * N))[:, ::2])
    ro = np.empty(N)
    ro.setflags(write=False)
    with pytest.raises(ValueError, match="out must be a writable"):
        ROBOT.inverse_dynamics(GOOD, GOOD, GOOD, out=ro)
    out = np.empty((N, N))
    assert ROBOT.mass_matrix(GOOD, out=out) is out
    np.testing.assert_array_equal(out, ROBOT.mass_matrix(GOOD))


# ---------------------------------------------------------------- model parameters
def replace_link(k: int, field: str, value):
    values = {
        "mass": ROBOT.masses,
        "com": np.array([ROBOT.link(i)["com"] for i in range(N)]),
        "inertia": np.array([ROBOT.link(i)["inertia"] for i in range(N)]),
        "axis": np.array([ROBOT.link(i)["axis"] for i in range(N)]),
        "joint_rotation": np.array([ROBOT.link(i)["rotation"] for i in range(N)]),
        "joint_origin": np.array([ROBOT.link(i)["origin"] for i in range(N)]),
    }[field]
    values[k] = value
    return ROBOT._replace(**{field: values})


NAME2 = ROBOT.link_names[2]
JOINT2 = ROBOT.joint_names[2]


def test_negative_mass():
    with pytest.raises(ValueError, match=rf"link '{NAME2}': mass must be finite and >= 0"):
        replace_link(2, "mass", -1.0)


def test_inertia_not_positive_semi_definite():
    with pytest.raises(ValueError, match=rf"link '{NAME2}': inertia izz = -0.1 is negative"):
        replace_link(2, "inertia", np.diag([1.0, 1.0, -0.1]))
    R = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
    with pytest.raises(ValueError, match=rf"link '{NAME2}': inertia is not positive semi-def"):
        replace_link(2, "inertia", R @ np.diag([1.0, 1.0, -0.1]) @ R.T)
    # Semi-definite is physical: a thin rod along z (I = diag(1, 1, 0)), a point mass (0).
    replace_link(2, "inertia", np.diag([1.0, 1.0, 0.0]))
    replace_link(2, "inertia", np.zeros((3, 3)))


def test_inertia_triangle_inequality():
    with pytest.raises(ValueError, match=rf"link '{NAME2}': inertia violates the triangle"):
        replace_link(2, "inertia", np.diag([1.0, 1.0, 2.5]))
    # The limit Izz = Ixx + Iyy (a flat plate) is physical and allowed.
    replace_link(2, "inertia", np.diag([1.0, 1.5, 2.5]))


def test_inertia_not_symmetric():
    bad = np.diag([1.0, 1.0, 1.0])
    bad[0, 1] = 0.1
    with pytest.raises(ValueError, match=rf"link '{NAME2}': inertia is not symmetric"):
        replace_link(2, "inertia", bad)


def test_massless_link_with_inertia():
    with pytest.raises(ValueError, match=rf"link '{NAME2}': a massless link must have zero"):
        replace_link(2, "mass", 0.0)


def test_zero_axis():
    with pytest.raises(ValueError, match=rf"joint '{JOINT2}': axis has zero length"):
        replace_link(2, "axis", np.zeros(3))


def test_not_a_rotation():
    with pytest.raises(ValueError, match=rf"joint '{JOINT2}': joint_rotation is not a rotation"):
        replace_link(2, "joint_rotation", np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="tip_rotation is not a rotation"):
        ROBOT._replace(tip_rotation=2 * np.eye(3))


@pytest.mark.parametrize("field", ["mass", "com", "joint_origin", "axis"])
def test_non_finite_parameter_names_the_row(field):
    value = np.nan if field == "mass" else np.array([0.0, np.nan, 1.0])
    label = f"link '{NAME2}'" if field in ("mass", "com") else f"joint '{JOINT2}'"
    with pytest.raises(ValueError, match=rf"{label}: {field} is not finite"):
        replace_link(2, field, value)


@pytest.mark.parametrize(("field", "shape"), [("mass", (N + 1,)), ("com", (N, 2)),
                                               ("inertia", (N, 3)), ("axis", (N,)),
                                               ("gravity", (2,)), ("tip_origin", (4,))])
def test_parameter_shapes(field, shape):
    with pytest.raises(ValueError, match=rf"{field} must have shape"):
        ROBOT._replace(**{field: np.zeros(shape)})


def test_joint_types_and_counts():
    with pytest.raises(ValueError, match=rf"joint '{ROBOT.joint_names[0]}': type must be"):
        ROBOT._replace(joint_types=["spherical"] + ["revolute"] * (N - 1))
    with pytest.raises(ValueError, match="one per joint"):
        ROBOT._replace(link_names=ROBOT.link_names[:-1])


@pytest.mark.parametrize("field", ["viscous", "coulomb", "armature"])
def test_negative_friction_and_armature(field):
    values = np.zeros(N)
    values[2] = -0.5
    with pytest.raises(ValueError, match=rf"joint '{JOINT2}': {field} must be >= 0"):
        ROBOT._replace(**{field: values})


def test_limits():
    pos = ROBOT.joint_limits.position.copy()
    pos[2] = (1.0, -1.0)
    with pytest.raises(ValueError, match=rf"joint '{JOINT2}': lower position limit"):
        ROBOT._replace(position_limits=pos)
    vel = ROBOT.joint_limits.velocity.copy()
    vel[2] = 0.0
    with pytest.raises(ValueError, match=rf"joint '{JOINT2}': velocity_limits must be > 0"):
        ROBOT._replace(velocity_limits=vel)
    tor = ROBOT.joint_limits.torque.copy()
    tor[2] = np.nan
    with pytest.raises(ValueError, match=rf"joint '{JOINT2}': torque_limits is not finite"):
        ROBOT._replace(torque_limits=tor)
    # Infinite limits mean "none".
    free = ROBOT._replace(velocity_limits=np.inf, torque_limits=np.full(N, np.inf))
    assert np.all(np.isinf(free.joint_limits.velocity))


def test_model_transformations():
    with pytest.raises(ValueError, match="mass_factor must be finite and > 0"):
        ROBOT.scaled(0.0)
    with pytest.raises(ValueError, match="mass_factor must be finite and > 0"):
        ROBOT.scaled(np.nan)
    m = ROBOT.masses
    m[1] = -2.0
    with pytest.raises(ValueError, match=rf"link '{ROBOT.link_names[1]}': mass must be >= 0"):
        ROBOT.with_masses(m)
    with pytest.raises(ValueError, match=r"masses must have shape"):
        ROBOT.with_masses(ROBOT.masses[:-1])
    with pytest.raises(ValueError, match="payload: mass must be finite and >= 0"):
        ROBOT.with_payload(-1.0)
    with pytest.raises(ValueError, match="payload: inertia izz = -0.1 is negative"):
        ROBOT.with_payload(5.0, (0, 0, 0.1), np.diag([0.1, 0.1, -0.1]))
    with pytest.raises(ValueError, match="payload: inertia violates the triangle"):
        ROBOT.with_payload(5.0, (0, 0, 0.1), np.diag([0.1, 0.1, 0.3]))
    with pytest.raises(ValueError, match="payload com must have shape"):
        ROBOT.with_payload(5.0, (0, 0.1))
    with pytest.raises(ValueError, match="payload mass must be a number"):
        ROBOT.with_payload("heavy")
