"""Real robot descriptions nobody here wrote (the example-robot-data wheel): each loaded with
its tip and locks and compared with Pinocchio's reduced model of the same file (tau, M, qdd,
every frame pose, the flange Jacobian over 50 random states, 1e-9 relative), written back with
to_urdf and reloaded (1e-12), and built into an FMU with `soacosim fmu build --urdf --tip
--lock` whose free fall over 1 s equals Robot.forward_dynamics integrated by the same RK4."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from cosim.cli import main as cli_main
from fmu.runner import Session
from plant import Robot

_spec = importlib.util.spec_from_file_location(
    "robot_corpus", Path(__file__).parent / "data" / "robot_corpus.py")
corpus = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)

NAMES = list(corpus.CORPUS)
# The installed console script (`python -m cosim` from the repository root would import the
# source folders, which lack the compiled extension).
SOACOSIM = str(Path(sys.executable).with_name("soacosim"))


def test_corpus_is_installed_with_meshes():
    """The test dependency really ships URDFs and their meshes on disk."""
    assert len(NAMES) >= 10
    for name in NAMES:
        assert (corpus.ROBOTS / corpus.CORPUS[name][0]).is_file(), name
    assert any((corpus.ROBOTS / "ur_description" / "meshes").rglob("*.stl"))


@pytest.fixture(scope="module")
def robots() -> dict[str, Robot]:
    return {name: corpus.load(name) for name in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_matches_pinocchio_reduced_model(robots, name):
    robot = robots[name]
    worst = corpus.compare(robot, corpus.ROBOTS / corpus.CORPUS[name][0], states=50, seed=1)
    assert all(v <= corpus.TOL for v in worst.values()), (name, worst)


def test_tips_and_locks_are_the_expected_ones(robots):
    assert robots["ur5"].tip_name == "tool0" and robots["ur5"].dof == 6  # REP-199 default
    panda = robots["panda"]
    assert panda.dof == 7 and panda.tip_name == "panda_hand_tcp"
    # The second finger mimics the first: it follows the lock.
    assert panda.locked == {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}
    assert robots["so101"].locked == {"gripper": 0.5}
    assert robots["tiago_arm"].joint_names[0] == "torso_lift_joint"
    assert robots["tiago_arm"].joint_types[0] == "prismatic"
    # Locked at 0 clipped into range where no value is given.
    baxter = robots["baxter_right_arm"]
    assert baxter.dof == 7 and "left_s0" in baxter.locked


def assert_same_dynamics(a: Robot, b: Robot, tol: float) -> None:
    da, db = a.description(), b.description()
    for key, value in da.items():
        x, y = np.asarray(value, float), np.asarray(db[key], float)
        scale = max(1.0, float(np.max(np.abs(x), initial=0.0)))
        assert np.max(np.abs(x - y), initial=0.0) <= tol * scale, key
    rng = np.random.default_rng(0)
    for _ in range(10):
        q, qd, qdd, tau = corpus.random_state(a, rng)
        for f in ("inverse_dynamics",):
            x, y = getattr(a, f)(q, qd, qdd), getattr(b, f)(q, qd, qdd)
            assert np.max(np.abs(x - y)) <= tol * max(1.0, np.max(np.abs(y)))
        x, y = a.forward_dynamics(q, qd, tau), b.forward_dynamics(q, qd, tau)
        assert np.max(np.abs(x - y)) <= tol * 10 * max(1.0, np.max(np.abs(y)))
        for frame in a.frames:
            assert np.max(np.abs(a.frame_pose(q, frame) - b.frame_pose(q, frame))) <= tol


@pytest.mark.parametrize("name", NAMES)
def test_round_trip(robots, name, tmp_path):
    robot = robots[name]
    back = Robot.from_urdf(robot.to_urdf(tmp_path / f"{name}.urdf"))
    assert back.joint_names == robot.joint_names and back.tip_name == robot.tip_name
    assert sorted(back.frames) == sorted(robot.frames) and back.locked == robot.locked
    assert_same_dynamics(robot, back, 1e-12)


def rk4(robot: Robot, x: np.ndarray, seconds: float, h: float) -> np.ndarray:
    n = robot.dof
    tau = np.zeros(n)

    def f(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x[n:], robot.forward_dynamics(x[:n], x[n:], tau)])

    for _ in range(round(seconds / h)):
        k1 = f(x)
        k2 = f(x + (0.5 * h) * k1)
        k3 = f(x + (0.5 * h) * k2)
        k4 = f(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


# The FMU's internal RK4 step per robot: the joint damping of TIAGo (1 N m s/rad on links of
# ~1e-4 kg m^2) and of the xArm7 is too stiff for explicit RK4 at 1 ms (it diverges; the FMU
# then discards the step).
# The Allegro finger's friction (damping 3-10 N m s/rad, Coulomb 5-12 N m on links of
# ~1e-5 kg m^2: a time constant of ~1 us) no explicit step follows; it is not run.
STIFF = {"tiago_arm": 1e-4, "xarm7": 1e-4, "icub_right_arm": 1e-4}
FMU_ROBOTS = {name: STIFF.get(name, 1e-3) for name in NAMES if name != "allegro_index"}


def build_fmu(name: str, out: Path, subprocess_cli: bool, h: float = 1e-3) -> Path:
    args = ["fmu", "build", "--urdf", *corpus.cli_args(name), "--out", str(out),
            "--h-internal", repr(h)]
    if subprocess_cli:  # the installed console command, as a user runs it
        proc = subprocess.run([SOACOSIM, *args], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
    else:
        assert cli_main(args) == 0
    return out


@pytest.mark.parametrize("name", FMU_ROBOTS)
def test_fmu_free_fall_equals_rk4(robots, name, tmp_path):
    robot = robots[name]
    h = FMU_ROBOTS[name]
    # A fixed link is checked on the body it merges into: only the links whose merged body
    # is inconsistent are repaired (pr2's fixed links are not).
    repaired = bool(robot.inertia_repairs)
    with (pytest.warns(UserWarning, match="replaced by the nearest consistent inertia")
          if repaired else contextlib.nullcontext()):
        path = build_fmu(name, tmp_path / f"{name}.fmu", subprocess_cli=name == "panda", h=h)
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as z:
        source = json.loads(z.read("resources/source.json"))
    file, kwargs = corpus.CORPUS[name]
    assert source["urdf"] == str(corpus.ROBOTS / file)
    assert source["tip"] == robot.tip_name and source["lock"] == robot.locked
    lim = robot.joint_limits.position
    q0 = np.where(np.isfinite(lim).all(axis=1), np.nan_to_num(lim).mean(axis=1), 0.3)
    with Session(path) as s:
        s.set(s.names("q0"), q0)
        s.initialize()
        t = 0.0
        for _ in range(10):
            s.fmu.doStep(t, 0.1)
            t += 0.1
        got = s.get(s.names("q") + s.names("qd"))
    want = rk4(robot, np.concatenate([q0, np.zeros(robot.dof)]), 1.0, h)
    assert np.all(np.isfinite(want)) and np.max(np.abs(want[robot.dof:])) > 1e-3  # it moved
    err = np.abs(got - want) / np.maximum(1.0, np.abs(want))
    assert err.max() <= 1e-12, (name, err.max())
    assert math.isclose(t, 1.0)


def test_fmu_info_shows_source_tip_and_locks(tmp_path, capsys):
    path = build_fmu("panda", tmp_path / "panda.fmu", subprocess_cli=False)
    capsys.readouterr()
    assert cli_main(["fmu", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert (f"built from {corpus.ROBOTS / corpus.CORPUS['panda'][0]}: tip panda_hand_tcp, "
            "locked panda_finger_joint1=0.02, panda_finger_joint2=0.02") in out


def test_robot_info(capsys):
    args = ["robot", "info", *corpus.cli_args("panda")]
    assert cli_main(args) == 0
    out = capsys.readouterr().out
    assert "panda: 7 joints from 'panda_link0' to tip 'panda_hand_tcp'" in out
    assert "locked: panda_finger_joint1=0.02, panda_finger_joint2=0.02" in out
    assert "merged into panda_link7: panda_link8, panda_hand, panda_leftfinger" in out
    assert cli_main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    robot = corpus.load("panda")
    assert doc["dof"] == 7 and doc["frames"] == robot.frames
    assert doc["total_mass"] == pytest.approx(robot.masses.sum(), rel=1e-15)
    assert [j["torque_limit"] for j in doc["joints"]] == robot.joint_limits.torque.tolist()
    # Without a tip, the branched hand is an error listing the candidates: one line, rc 2.
    proc = subprocess.run([SOACOSIM, "robot", "info",
                           str(corpus.ROBOTS / corpus.CORPUS["panda"][0])],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "pass tip= one of: panda_hand_tcp, panda_leftfinger, panda_rightfinger" in proc.stderr


def test_estimate_inertia_from_real_meshes(tmp_path, capsys):
    """UR5 made kinematics-only (its <inertial> elements removed): refused, then estimated
    from its collision STL meshes (package:// resolved through package_dirs) at one density
    so that the moving links weigh the vendor's total."""
    import re

    file = corpus.ROBOTS / corpus.CORPUS["ur5"][0]
    path = tmp_path / "ur5_kinematics_only.urdf"
    path.write_text(re.sub(r"<inertial>.*?</inertial>", "", file.read_text(), flags=re.S))
    with pytest.raises(ValueError, match="kinematics-only description.*'shoulder_link'"):
        Robot.from_urdf(path)
    vendor = corpus.load("ur5")
    total = float(vendor.masses.sum())
    share = corpus.ROBOTS.parent.parent  # holds the package folder "example-robot-data"
    robot = Robot.from_urdf(path, estimate_inertia={"total_mass": total}, package_dirs=[share])
    assert robot.masses.sum() == pytest.approx(total, rel=1e-12)
    assert all(s.startswith("estimated (") and "mesh" in s for s in robot.inertia_source)
    # Uniform density is not the vendor's motors-and-shells, but metres, the right mesh per
    # link and the scale are: every link within a factor 2.5 of the vendor's mass.
    ratio = robot.masses / vendor.masses
    assert np.all((ratio > 0.4) & (ratio < 2.5)), ratio
    assert cli_main(["robot", "info", str(path), "--estimate-mass", repr(total),
                     "--package-dir", str(share)]) == 0
    assert "warning: link 'shoulder_link': inertia estimated (" in capsys.readouterr().out


def test_chain_from_a_base_link():
    """base= fixes a link to the world: Baxter's right arm from its mount. Against Pinocchio's
    model of the whole robot with every other joint locked at 0: poses relative to the mount,
    the same M, and tau with gravity turned into the mount's axes."""
    import pinocchio as pin

    file = corpus.ROBOTS / corpus.CORPUS["baxter_right_arm"][0]
    robot = Robot.from_urdf(file, base="right_arm_mount", tip="right_gripper")
    assert robot.joint_names == ["right_s0", "right_s1", "right_e0", "right_e1", "right_w0",
                                 "right_w1", "right_w2"]
    assert robot.loaded["base"] == "right_arm_mount" and "head_pan" not in robot.frames
    full = pin.buildModelFromUrdf(str(file))
    lock = [j for j in range(1, full.njoints) if full.names[j] not in robot.joint_names]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    base = data.oMf[model.getFrameId("right_arm_mount", pin.BODY)]
    rigid = robot._replace(viscous=None, coulomb=None,
                           gravity=base.rotation.T @ model.gravity.linear)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, qd, qdd, _ = corpus.random_state(robot, rng)
        pin.framesForwardKinematics(model, data, q)
        for f in ("right_upper_shoulder", "right_wrist", "right_gripper"):
            want = (base.inverse() * data.oMf[model.getFrameId(f, pin.BODY)]).homogeneous
            assert np.max(np.abs(robot.frame_pose(q, f) - want)) <= 1e-12
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        assert np.max(np.abs(robot.mass_matrix(q) - M)) <= 1e-12 * np.max(np.abs(M))
        tau = pin.rnea(model, data, q, qd, qdd)
        assert np.max(np.abs(rigid.inverse_dynamics(q, qd, qdd) - tau)) <= 1e-12 * np.max(
            np.abs(tau))
