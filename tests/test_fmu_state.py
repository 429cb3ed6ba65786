"""FMU state: get/set and serialize/deserialize (also in a fresh process) continue bit for
bit; instances in threads share nothing."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
from fmpy import extract

import fmu
from fmu.runner import Session

STEP = 1e-3


def inputs(k: int) -> np.ndarray:
    """Deterministic inputs for step k: 6 torques and a flange wrench."""
    t = k * STEP
    return np.array([300 * np.sin(3 * t), -200 * np.cos(2 * t), 150 * np.sin(t), 20.0, -10.0,
                     5 * np.sin(7 * t), 1.0, 2.0, 0.5, 10 * np.sin(t), -5.0, 20.0])


def run(s: Session, k0: int, steps: int) -> np.ndarray:
    names = s.names("tau") + s.names("f_tip", 6)
    outs = s.names("q") + s.names("qd") + s.names("qdd") + s.names("v_tip", 6)
    rows = []
    for k in range(k0, k0 + steps):
        s.set(names, inputs(k))
        s.fmu.doStep(k * STEP, STEP)
        rows.append(s.get(outs))
    return np.array(rows)


START = {"q0[2]": 0.3, "q0[3]": -0.2, "qd0[1]": 0.5, "joint[2].viscous": 3.0}


def test_get_set_state_continues_identically() -> None:
    with Session(fmu.default_fmu()) as s:
        s.initialize(START)
        run(s, 0, 50)
        state = s.fmu.getFMUstate()
        first = run(s, 50, 100)
        # change a tunable parameter after the snapshot: the restore must undo it
        s.set(["link[3].mass", "h_internal"], [10.0, 1e-4])
        run(s, 150, 10)
        s.fmu.setFMUstate(state)
        second = run(s, 50, 100)
        s.fmu.freeFMUstate(state)
    assert np.array_equal(first, second)


CHILD = r"""
import sys
import numpy as np
sys.path.insert(0, sys.argv[2])
from test_fmu_state import START, run
import fmu
from fmu.runner import Session
blob = bytes.fromhex(open(sys.argv[1]).read())
with Session(fmu.default_fmu()) as s:
    s.initialize()                       # other start values: the state overrides them
    state = s.fmu.deSerializeFMUstate(blob)
    s.fmu.setFMUstate(state)
    s.fmu.freeFMUstate(state)
    out = run(s, 50, 100)
sys.stdout.write(out.tobytes().hex())
"""


def test_serialized_state_continues_in_a_new_process(tmp_path: Path) -> None:
    with Session(fmu.default_fmu()) as s:
        s.initialize(START)
        run(s, 0, 50)
        state = s.fmu.getFMUstate()
        blob = s.fmu.serializeFMUstate(state)
        s.fmu.freeFMUstate(state)
        here = run(s, 50, 100)
    (tmp_path / "state.hex").write_text(bytes(blob).hex())
    res = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path / "state.hex"),
                          str(Path(__file__).parent)], capture_output=True, text=True, check=True)
    there = np.frombuffer(bytes.fromhex(res.stdout), dtype=float).reshape(here.shape)
    assert np.array_equal(here, there)


def test_foreign_state_is_rejected(tmp_path: Path) -> None:
    from plant import Robot

    other = fmu.build(Robot.irb6620().scaled(1.1), tmp_path / "other.fmu")
    with Session(fmu.default_fmu()) as s:
        s.initialize()
        state = s.fmu.getFMUstate()
        blob = bytes(s.fmu.serializeFMUstate(state))
        s.fmu.freeFMUstate(state)
    with Session(other) as s:
        s.initialize()
        try:
            s.fmu.deSerializeFMUstate(blob)
        except Exception:
            pass
        else:
            raise AssertionError("a state of another FMU was accepted")
        assert any("another FMU" in m for m in s.errors())


def test_instances_in_threads_share_nothing(tmp_path: Path) -> None:
    path = fmu.default_fmu()
    # One extraction: every instance lives in the same loaded library.
    unzipdir = extract(str(path), str(tmp_path / "x"))
    starts = [{"q0[2]": 0.1 * i, "link[4].mass": 50.0 + 10 * i} for i in range(3)]

    def job(i: int, out: dict[int, np.ndarray]) -> None:
        with Session(path, instance_name=f"r{i}", unzipdir=unzipdir) as s:
            s.initialize(starts[i])
            out[i] = run(s, 0, 300)

    sequential: dict[int, np.ndarray] = {}
    for i in range(3):
        job(i, sequential)
    parallel: dict[int, np.ndarray] = {}
    threads = [threading.Thread(target=job, args=(i, parallel)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(3):
        assert np.array_equal(parallel[i], sequential[i])
    assert not np.array_equal(sequential[0], sequential[1])
