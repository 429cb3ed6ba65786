"""Trajectory blocks: exact derivatives (vs central differences), the ellipse's IK
(vs the analytic path), and rejection of trajectories the robot cannot follow."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import EllipseTrajectory, JointSines, QuinticWaypoints, TrajectoryError
from controllers.trajectory import _jdot_qd, _rotation_log
from plant.robot import Robot


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.irb6620()


@pytest.fixture(scope="module")
def ellipse(robot: Robot) -> EllipseTrajectory:
    return EllipseTrajectory.irb6620_default(robot)


def _fd_check(traj, times, h=1e-5, tol=1e-6):
    for t in times:
        q, qd, qdd = traj.evaluate(t)
        qp, qdp, _ = traj.evaluate(t + h)
        qm, qdm, _ = traj.evaluate(t - h)
        scale_v = max(1.0, np.max(np.abs(qd)))
        scale_a = max(1.0, np.max(np.abs(qdd)))
        assert np.max(np.abs((qp - qm) / (2 * h) - qd)) < tol * scale_v, t
        assert np.max(np.abs((qdp - qdm) / (2 * h) - qdd)) < tol * scale_a, t


def test_sines_derivatives_match_finite_differences():
    rng = np.random.default_rng(1)
    _fd_check(JointSines.irb6620_default(), rng.uniform(0.0, 20.0, 25))
    ramped = JointSines.irb6620_default(ramp=1.5)
    _fd_check(ramped, np.concatenate([rng.uniform(0.01, 1.49, 15), [1.5 + 1e-3, 3.0]]))


def test_sines_start_and_ramp():
    s = JointSines.irb6620_default()
    q, qd, _ = s.evaluate(0.0)
    np.testing.assert_allclose(q, s.parameters["offset"], atol=1e-15)
    np.testing.assert_allclose(qd, 2 * np.pi * s.parameters["frequency_hz"] *
                               s.parameters["amplitude"], rtol=1e-14)
    r = JointSines.irb6620_default(ramp=2.0)
    q, qd, qdd = r.evaluate(0.0)
    np.testing.assert_allclose(q, r.parameters["offset"], atol=1e-15)
    assert np.all(qd == 0.0) and np.all(qdd == 0.0)
    # C2 across the end of the ramp
    a = r.evaluate(2.0 - 1e-9)
    b = r.evaluate(2.0 + 1e-9)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-6)


def test_quintic_waypoints(robot):
    wp = np.array([[0, 0, 0, 0, 0.5, 0], [0.5, 0.3, -0.2, 0.4, 0.8, 0.2], [0.2, 0.1, 0.0, 0.0,
                                                                          0.3, -0.3]])
    tr = QuinticWaypoints([0.0, 2.0, 3.5], wp)
    for t, p in zip([0.0, 2.0, 3.5], wp, strict=True):
        q, qd, qdd = tr.evaluate(t)
        np.testing.assert_allclose(q, p, atol=1e-14)
        assert np.max(np.abs(qd)) < 1e-12 and np.max(np.abs(qdd)) < 1e-12
    _fd_check(tr, np.linspace(0.05, 3.45, 30))
    tr.check(robot, 4.0)
    with pytest.raises(ValueError, match="increase strictly"):
        QuinticWaypoints([0.0, 2.0, 2.0], wp)
    with pytest.raises(ValueError, match="waypoints"):
        QuinticWaypoints([0.0, 2.0], wp)


def test_default_sines_inside_limits_and_torques(robot):
    s = JointSines.irb6620_default()
    s.check(robot, 20.0)
    lim = robot.joint_limits.torque
    Q, QD, QDD = s.sample(np.linspace(0.0, 20.0, 801))
    for model in (robot, robot.scaled(1.5)):
        tau = np.array([model.inverse_dynamics(q, qd, a) for q, qd, a in zip(Q, QD, QDD,
                                                                              strict=True)])
        assert np.all(np.abs(tau) < lim), np.abs(tau).max(0) / lim


def test_check_names_joint_time_and_value(robot):
    fast = JointSines([0.5] * 6, [0.2, 0.2, 0.2, 0.2, 0.2, 1.5], offset=[0, 0.3, -0.3, 0, 0.6, 0])
    with pytest.raises(TrajectoryError, match=r"joint 'joint_6' speed 4\.71\d* rad/s at t = "):
        fast.check(robot, 5.0)
    wide = JointSines([0.5, 3.0, 0, 0, 0, 0], 0.05, dof=6)
    with pytest.raises(TrajectoryError, match=r"joint 'joint_2' position .* above the upper"):
        wide.check(robot, 5.0)


def test_jdot_qd_matches_finite_differences(robot):
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        h = 1e-6
        fd = (robot.jacobian(q + h * qd) - robot.jacobian(q - h * qd)) @ qd / (2 * h)
        np.testing.assert_allclose(_jdot_qd(robot, q, qd), fd, atol=1e-7)


def test_jacobian_twist_is_time_derivative_of_pose(robot):
    # The ellipse's qd = J^-1 [0; p'] assumes J qd = [omega; d p_flange / dt].
    q, qd, h = np.array([0.2, 0.3, -0.4, 0.5, 0.9, 0.1]), np.linspace(-0.5, 0.6, 6), 1e-6
    Tp, Tm = robot.tip_pose(q + h * qd), robot.tip_pose(q - h * qd)
    v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
    w = _rotation_log(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
    np.testing.assert_allclose(robot.jacobian(q) @ qd, np.concatenate([w, v]), atol=1e-8)


def test_ellipse_ik_reproduces_flange_path(robot, ellipse):
    rng = np.random.default_rng(7)
    # many times, mostly between grid nodes, over more than one period
    times = np.concatenate([rng.uniform(0.0, 9.0, 300), np.arange(0.0, 4.0, 0.01)])
    Rd = ellipse.orientation
    worst_p = worst_o = 0.0
    for t in times:
        q, qd, qdd = ellipse.evaluate(t)
        T = robot.tip_pose(q)
        p, pd, pdd = ellipse.flange_path(t)
        worst_p = max(worst_p, np.linalg.norm(T[:3, 3] - p))
        worst_o = max(worst_o, np.linalg.norm(_rotation_log(Rd @ T[:3, :3].T)))
        # the velocity is the path's too (J qd = [0; p'])
        twist = robot.jacobian(q) @ qd
        assert np.linalg.norm(twist[3:] - pd) < 1e-5 and np.linalg.norm(twist[:3]) < 1e-5
    assert worst_p <= 1e-6, worst_p
    assert worst_o <= 1e-6, worst_o


def test_ellipse_derivatives_and_limits(robot, ellipse):
    rng = np.random.default_rng(11)
    _fd_check(ellipse, rng.uniform(0.0, 8.0, 25))
    ellipse.check(robot, 8.0)
    assert ellipse.min_singular_value > 0.05


def test_unreachable_ellipse_rejected_at_construction(robot):
    q_seed = np.array([0.0, 0.3, -0.3, 0.0, 0.9, 0.0])
    far = robot.tip_pose(q_seed)[:3, 3] + np.array([1.5, 0.0, 0.0])  # ~3.3 m out: beyond reach
    with pytest.raises(TrajectoryError, match="unreachable"):
        EllipseTrajectory(robot, far, (0.3, 0.2), 4.0, q_seed=q_seed)


def test_ellipse_too_fast_or_singular_rejected(robot):
    fast = EllipseTrajectory(robot, robot.tip_pose([0, 0.3, -0.3, 0, 0.9, 0])[:3, 3],
                             (0.3, 0.2), 0.5, q_seed=[0, 0.3, -0.3, 0, 0.9, 0])
    with pytest.raises(TrajectoryError, match=r"joint '.*' speed .* at t = "):
        fast.check(robot, 1.0)
    # a wrist bent by only 0.02 rad sits next to the q5 = 0 wrist singularity
    seed = [0, 0.3, -0.3, 0, 0.02, 0]
    with pytest.raises(TrajectoryError, match=r"singularity at t = .*smallest singular value"):
        EllipseTrajectory(robot, robot.tip_pose(seed)[:3, 3], (0.05, 0.05), 4.0, q_seed=seed)


def test_trajectory_bad_parameters(robot):
    with pytest.raises(ValueError, match="frequency_hz"):
        JointSines([0.1] * 6, [-1.0] * 6)
    with pytest.raises(ValueError, match="give dof"):
        JointSines(0.1, 0.2)
    with pytest.raises(ValueError, match="semi_axes"):
        EllipseTrajectory(robot, [1.5, 0, 1.5], (0.0, 0.2), 4.0)
    with pytest.raises(ValueError, match="period"):
        EllipseTrajectory(robot, [1.5, 0, 1.5], (0.3, 0.2), -1.0)
    with pytest.raises(ValueError, match="orthonormal"):
        EllipseTrajectory(robot, [1.5, 0, 1.5], (0.3, 0.2), 4.0, axes=[[1, 0, 0], [1, 1, 0]])


@pytest.mark.parametrize("make", ["sines", "sines_ramp", "ellipse"])
def test_sample_rows_are_evaluate(robot, make):
    """sample() computes every time at once (the limit check's 20 001 samples, issue 13);
    each row is evaluate(t) to within an ulp or two of its value, before, inside and after
    a ramp and at period boundaries."""
    traj = {"sines": lambda: JointSines.irb6620_default(),
            "sines_ramp": lambda: JointSines.irb6620_default(ramp=1.5),
            "ellipse": lambda: EllipseTrajectory.irb6620_default(robot)}[make]()
    times = np.concatenate([np.linspace(-0.5, 9.0, 1901), [0.0, 1.5, 4.0, 8.0,
                                                          np.nextafter(4.0, 0.0)]])
    got = traj.sample(times)
    for k, t in enumerate(times):
        for g, want in zip(got, traj.evaluate(t), strict=True):
            np.testing.assert_allclose(g[k], want, rtol=0,
                                       atol=4e-16 * max(1.0, float(np.abs(want).max())))


def test_check_past_the_first_piece_names_the_first_violation(robot):
    """The check samples piece by piece (SAMPLE_CHUNK times, bounded memory): a speed
    violation at 30 s, well past the first piece, is found at the same sample as a search
    of the whole sampled trajectory."""
    from controllers.trajectory import SAMPLE_CHUNK

    wp = np.zeros((3, 6))
    wp[2, 0] = 2.0  # joint 1 turns 2 rad in 0.5 s: peak 7.5 rad/s
    move = QuinticWaypoints([0.0, 30.0, 30.5], wp)
    ts = np.linspace(0.0, 40.0, 40001)
    assert 30.0 / 1e-3 > SAMPLE_CHUNK
    _, QD, _ = move.sample(ts)
    first = int(np.argmax(np.abs(QD[:, 0]) > robot.joint_limits.velocity[0] * (1 + 1e-12)))
    with pytest.raises(TrajectoryError, match=rf"joint 'joint_1' speed \S+ rad/s at "
                                              rf"t = {ts[first]:.4f} s is beyond"):
        move.check(robot, 40.0)


def test_evaluate_leaves_the_blocks_outputs(robot):
    """evaluate(t) returns new arrays and leaves what outputs() last gave (the ellipse's
    outputs are views of one Horner buffer)."""
    for traj in (JointSines.irb6620_default(), EllipseTrajectory.irb6620_default(robot)):
        out = traj.outputs(0.7, {})
        kept = {k: v.copy() for k, v in out.items()}
        traj.evaluate(2.3)
        traj.sample([1.1, 3.3])
        for k, v in out.items():
            np.testing.assert_array_equal(v, kept[k])
