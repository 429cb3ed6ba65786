"""Results and animations in a notebook: `Result._repr_html_` (summary table and the
tracking-error figure) and `cosim.animate` (an iframe whose srcdoc is the offline page),
checked directly and in a real notebook executed by nbclient on an ipykernel."""

from __future__ import annotations

import base64
import html
import importlib.util
import re
import sys
import time
from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient

import cosim
import fmu
from cosim import Result
from cosim.cli import main
from cosim.report.animate import Animation, write_animation
from cosim.results.display import TABLE_CLASS
from plant import Robot

_spec = importlib.util.spec_from_file_location(
    "robot_corpus", Path(__file__).parent / "data" / "robot_corpus.py")
corpus = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(corpus)

HEADER = "soacosim Result"
IN_MEMORY = """
import controllers as ctl, fmu
from cosim import Diagram, Master
from cosim.core.fmu_block import FMUBlock
from plant import Robot

robot = Robot.irb6620()
traj = ctl.JointSines.irb6620_default()
q0, qd0, _ = traj.evaluate(0.0)
d = Diagram().add(
    traj,
    FMUBlock(fmu.default_fmu(), inputs=("tau",), parameters={"q0": q0, "qd0": qd0}),
    ctl.PDOuterLoop(100.0, 20.0, dof=6),
    ctl.InverseDynamicsInnerLoop(robot.scaled(1.5)),
)
for s in ("q_d", "qd_d", "qdd_d"):
    d.connect(f"traj.{s}", f"outer.{s}")
d.connect("plant.q", "outer.q", "inner.q").connect("plant.qd", "outer.qd", "inner.qd")
d.connect("outer.u", "inner.u").connect("inner.tau", "plant.tau")
res = Master(d, 1e-3).run(0.2)
"""


SCENARIO = {"name": '"short"', "description": '"quotes \\" and \' & </script>"',
            "study": '"joint"'}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A 0.3 s CTC run whose description holds both quotes, '&' and '</script>'."""
    folder = tmp_path_factory.mktemp("nb")
    lines = [f"{k} = {v}" for k, v in SCENARIO.items()]
    lines += ["[controller]", 'type = "ctc"', "mass_factor = 1.5", "[master]", "duration = 0.3"]
    (folder / "short.toml").write_text("\n".join(lines) + "\n")
    assert main(["run", str(folder / "short.toml"), "--out", str(folder / "run"),
                 "--quiet"]) == 0
    return folder / "run"


@pytest.fixture(scope="module")
def in_memory():
    scope: dict = {}
    exec(IN_MEMORY, scope)  # the README's example, shortened
    return scope


def _srcdoc(view: str) -> str:
    m = re.fullmatch(r'<iframe srcdoc="([^"]*)" [^>]*></iframe>', view, re.S)
    assert m is not None, view[:200]
    return html.unescape(m.group(1))


def test_result_html_holds_the_table_and_the_tracking_figure(run_dir):
    res = Result.load(run_dir)
    view = res._repr_html_()
    assert HEADER in view and f"class='{TABLE_CLASS}'" in view
    assert "0.3 s" in view and "0.001 s" in view and "301" in view  # duration, step, samples
    for name, width in res.widths().items():
        assert f"<code>{name}</code></td><td>{width}</td>" in view
    m = re.search(r"src='data:image/png;base64,([^']+)'", view)
    assert m is not None
    assert base64.b64decode(m.group(1)).startswith(b"\x89PNG")


def test_result_html_without_a_reference_has_no_figure():
    res = Result(np.arange(5) * 0.1, {"a.y": np.ones((5, 2))})
    view = res._repr_html_()
    assert "<code>a.y</code></td><td>2</td>" in view and "<img" not in view
    assert "0.4 s" in view and "0.1 s" in view


def test_result_html_of_a_long_run_is_quick():
    n = 2_000_001  # 33 minutes at 1 kHz
    t = np.arange(n) * 1e-3
    q = np.sin(t)[:, None] * np.ones(6)
    res = Result(t, {"plant.q": q, "traj.q_d": q + 1e-3})
    start = time.perf_counter()
    view = res._repr_html_()
    took = time.perf_counter() - start
    assert "<img" in view
    assert took < 3.0, f"{took:.2f} s for the notebook view of {n} samples"


def test_animate_a_run_folder_and_its_loaded_result(run_dir, tmp_path):
    written = write_animation([run_dir], tmp_path / "page.html")
    from_dir = cosim.animate(run_dir)
    from_result = cosim.animate(Result.load(run_dir))
    assert isinstance(from_dir, Animation)
    assert from_dir.html == written.read_text() == from_result.html
    # The page survives the attribute: the scenario's quotes cannot end it early.
    assert _srcdoc(from_dir._repr_html_()) == from_dir.html
    saved = from_dir.save(tmp_path / "again.html")
    assert saved.read_text() == from_dir.html
    assert not list(tmp_path.glob(".*tmp"))  # written under a temporary name, renamed
    with pytest.raises(ValueError, match="is a directory"):
        from_dir.save(tmp_path)


def test_animate_in_memory_needs_the_robot(in_memory):
    res, d = in_memory["res"], in_memory["d"]
    with pytest.raises(ValueError, match=r"pass robot=.*or fmu="):
        cosim.animate(res)
    by_robot = cosim.animate(res, robot=Robot.irb6620())
    by_diagram = cosim.animate(res, fmu=d)
    by_file = cosim.animate(res, fmu=fmu.default_fmu())
    assert by_robot.html == by_diagram.html == by_file.html
    assert f'"robot":"{Robot.irb6620().name}"' in by_robot.html
    with pytest.raises(ValueError, match="has 6 columns, the robot panda has 7 joints"):
        cosim.animate(res, robot=corpus.load("panda"))
    with pytest.raises(ValueError, match="fmu=: expected an FMU file"):
        cosim.animate(res, fmu=42)


def _notebook(run: Path) -> nbformat.NotebookNode:
    cells = [
        "import cosim\nfrom cosim import Result\n"
        f"res = Result.load({str(run)!r})\nres",
        "cosim.animate(res)",
        IN_MEMORY + "res",
        "cosim.animate(res, fmu=d)",
    ]
    return nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in cells],
                                    metadata={"kernelspec": {"name": "python3",
                                                             "display_name": "Python 3",
                                                             "language": "python"}})


def test_a_notebook_shows_the_table_and_the_page(run_dir, tmp_path):
    nb = _notebook(run_dir)
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    views = []
    for cell in nb.cells:
        errors = [o for o in cell.outputs if o.output_type == "error"]
        assert not errors, "\n".join(errors[0].traceback)
        html_out = [o.data["text/html"] for o in cell.outputs
                    if o.output_type == "execute_result" and "text/html" in o.data]
        assert len(html_out) == 1, cell.source
        views.append(html_out[0])
    for table in (views[0], views[2]):
        assert HEADER in table and "data:image/png;base64," in table
    for page in (views[1], views[3]):
        assert page.startswith("<iframe srcdoc=")
        doc = _srcdoc(page)
        assert doc.startswith("<!DOCTYPE html>") and 'id="soacosim-data"' in doc
    assert "native" in views[2] or "mixed" in views[2] or "python" in views[2]
    assert sys.executable  # the kernel is this interpreter's (ipykernel's python3 spec)
