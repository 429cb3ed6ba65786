"""A second, independent importer: libcosimpy (the Open Simulation Platform's C++ master,
libcosim) runs the FMU and agrees with fmpy."""

from __future__ import annotations

import numpy as np
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

import fmu
from fmu.runner import Session

STEP = 1e-3
STEPS = 500
START = {"q0[2]": 0.4, "q0[3]": -0.3, "qd0[1]": 0.5, "tau[1]": 400.0, "tau[2]": -1500.0,
         "f_tip[6]": 50.0}


def test_libcosimpy_matches_fmpy() -> None:
    path = str(fmu.default_fmu())
    with Session(path, instantiate=False) as probe:
        vr = probe.vr
    outs = [f"q[{k}]" for k in range(1, 7)] + [f"qd[{k}]" for k in range(1, 7)] + \
        ["p_tip[1]", "p_tip[3]", "quat_tip[1]"]

    execution = CosimExecution.from_step_size(step_size=round(STEP * 1e9))  # nanoseconds
    index = execution.add_local_slave(CosimLocalSlave(fmu_path=path, instance_name="robot"))
    for name, value in START.items():
        assert execution.real_initial_value(index, vr[name], value)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    assert execution.step(STEPS)
    theirs = np.array(observer.last_real_values(index, [vr[n] for n in outs]))

    with Session(path) as s:
        s.initialize(START)
        for k in range(STEPS):
            s.fmu.doStep(k * STEP, STEP)
        ours = s.get(outs)
    # libcosim advances time in integer nanoseconds, so both take the same 1 ms steps.
    assert np.allclose(theirs, ours, rtol=1e-12, atol=1e-12), theirs - ours
    assert abs(ours[1] - 0.4) > 1e-3  # it moved
