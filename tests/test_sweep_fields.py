"""Scenario fields that sweeps vary: per-link plant mass errors and a computational delay
of whole samples between the controller's torque and the plant."""

import numpy as np
import pytest

from cosim.runner import run_scenario
from cosim.scenario import ScenarioError, build_diagram, load
from plant import Robot


def test_link_mass_factor_scales_each_plant_link():
    f = [1.1, 0.9, 1.0, 1.2, 0.8, 1.05]
    sc = load("joint_ctc_x1").with_changes(plant={"link_mass_factor": f, "mass_factor": 2.0})
    d, ctx = build_diagram(sc)
    d.blocks["plant"].close()
    robot = Robot.irb6620()
    np.testing.assert_array_equal(ctx["plant"].masses, robot.masses * 2.0 * np.array(f))
    k = 3  # each inertia scales with its link's mass
    np.testing.assert_allclose(ctx["plant"].link(k)["inertia"],
                               robot.link(k)["inertia"] * 2.0 * f[k], rtol=1e-15)
    np.testing.assert_array_equal(ctx["model"].masses, robot.masses)  # the controller's
    with pytest.raises(ScenarioError, match=r"\[plant\].link_mass_factor must be > 0"):
        load("joint_ctc_x1").with_changes(plant={"link_mass_factor": [1, 1, 1, 1, 0, 1]})
    with pytest.raises(ScenarioError, match=r"link_mass_factor needs 1 or 6 values"):
        build_diagram(load("joint_ctc_x1").with_changes(plant={"link_mass_factor": [1, 2]}))


def test_master_delay_applies_the_torque_of_the_previous_step():
    sc = load("joint_ctc_x1").with_changes(master={"duration": 0.02, "delay": 1},
                                           limits={"torque": False})
    res, _ = run_scenario(sc, progress=False)
    tau, applied = res["inner.tau"], res["delay1.y"]
    np.testing.assert_array_equal(applied[1:], tau[:-1])
    g = Robot.irb6620().gravity_torques(res["plant.q"][0])
    np.testing.assert_allclose(applied[0], g, rtol=1e-12)  # before the first: gravity
    with pytest.raises(ScenarioError, match=r"\[master\].delay"):
        load("joint_ctc_x1").with_changes(master={"delay": -1})
