"""FMI corner cases: a zero directional seed, a null FMU state, the stepFailed state."""

from __future__ import annotations

from ctypes import c_void_p

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

import fmu
from fmu.runner import Session

ERROR = 3


def test_all_zero_state_seed_gives_zero_derivatives():
    with Session(fmu.default_fmu(), kind="ModelExchange") as s:
        s.initialize({"q0[2]": 0.4, "q0[3]": -0.3})
        s.fmu.enterContinuousTimeMode()
        qdd = s.refs([f"qdd[{i}]" for i in range(1, 7)])
        zero = s.fmu.getDirectionalDerivative(qdd, [s.vr["q[1]"]], [0.0])
        assert zero == [0.0] * 6
        # the seed scales the derivative linearly (4th-order central differences)
        one = np.array(s.fmu.getDirectionalDerivative(qdd, [s.vr["q[2]"]], [1.0]))
        two = np.array(s.fmu.getDirectionalDerivative(qdd, [s.vr["q[2]"]], [2.0]))
        np.testing.assert_allclose(two, 2 * one, rtol=1e-6, atol=1e-9)
        assert np.all(np.isfinite(one)) and np.any(one != 0.0)


def test_free_null_fmu_state_is_ignored():
    with Session(fmu.default_fmu()) as s:
        s.initialize()
        f = s.fmu
        assert f.dll.fmi2FreeFMUstate(c_void_p(f.component), None) == 0
        f.doStep(0.0, 1e-3)  # still stepComplete, not error


def test_step_failed_refuses_doStep_until_a_state_is_restored():
    with Session(fmu.default_fmu()) as s:
        s.initialize()
        good = s.fmu.getFMUstate()
        s.set(["tau[6]"], [1e305])
        with pytest.raises(FMICallException) as info:
            s.fmu.doStep(0.0, 1.0)
        assert info.value.status == 2  # fmi2Discard: the step diverged
        with pytest.raises(FMICallException) as info:
            s.fmu.doStep(0.0, 1e-3)
        assert info.value.status == ERROR
        assert any("stepFailed" in m for m in s.errors())
        s.fmu.setFMUstate(good)
        s.set(["tau[6]"], [0.0])
        s.fmu.doStep(0.0, 1e-3)
        s.fmu.freeFMUstate(good)
