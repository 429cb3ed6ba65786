"""The animation page and `soacosim animate` without a browser: frames, data, errors
(tests/test_browser.py opens the pages in Chromium)."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.report.animate import animation_html, frame_indices, load_run
from cosim.report_html import write_report_html
from cosim.results.outputs import refresh_manifest
from plant import Robot


def test_frames_are_logged_samples_on_a_uniform_grid():
    t = np.arange(20001) * 1e-3
    idx = frame_indices(t, 25.0)
    assert idx[0] == 0 and idx[-1] == 20000 and idx.size == 501
    assert np.allclose(np.diff(t[idx]), 0.04)
    uneven = np.array([0.0, 0.01, 0.5, 0.52, 1.0])
    assert frame_indices(uneven, 2.0).tolist() == [0, 2, 4]
    long = np.arange(600001) * 1e-3  # 10 minutes: 2001 frames, not 15001
    assert frame_indices(long, 25.0).size == 2001
    with pytest.raises(ValueError, match="fps must be > 0"):
        frame_indices(t, 0.0)
    with pytest.raises(ValueError, match="no samples"):
        frame_indices(np.array([]), 25.0)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("anim")
    sc = tmp / "short.toml"
    sc.write_text('name = "short"\ndescription = "ends a script: </script> <b>"\n'
                  'study = "operational"\n[trajectory]\ntype = "ellipse"\n'
                  '[controller]\ntype = "actc"\nmass_factor = 1.5\n[master]\nduration = 0.5\n')
    out = tmp / "run"
    assert main(["run", str(sc), "--out", str(out), "--quiet", "--animate"]) == 0
    return out


def _page_data(page: str) -> dict:
    m = re.search(r'<script type="application/json" id="soacosim-data">(.*?)</script>', page,
                  re.S)
    assert m is not None
    return json.loads(m.group(1))


def test_run_animate_writes_a_self_contained_page(short_run):
    page = (short_run / "animation.html").read_text()
    assert "<script src" not in page and "Three.js Authors" in page  # library inlined
    assert 'id="time"' in page and 'id="play"' in page and 'id="speed"' in page
    # The description's "</script>" cannot end the data element early.
    assert page.count("</script>") == 3
    data = _page_data(page)
    run = data["runs"][0]
    res = load_run(short_run)
    assert run["description"] == "ends a script: </script> <b>"
    # 1 kHz log, 25 frames per second, and the last sample
    assert run["times"] == np.append(res.time[::40], res.time[-1]).tolist()
    assert len(run["bodies"]) == len(run["times"]) and len(run["bodies"][0]) == 7 * 12
    assert run["tau_limit"] == Robot.irb6620().joint_limits.torque.tolist()
    k = 7
    q = res["plant.q"][40 * k]
    T = Robot.irb6620().forward_kinematics(q)
    assert np.allclose(np.reshape(run["bodies"][k], (7, 12))[:, :3], T[:, :3, 3], atol=1e-6)


def test_animate_cli_errors_are_one_line_and_exit_2(short_run, tmp_path, capsys):
    cases = [
        ([str(tmp_path / "nope")], "not a run folder"),
        ([str(short_run)] * 3, "one or two RUN_DIRs, got 3"),
        ([str(short_run), "--fps", "0"], "--fps must be > 0"),
        ([str(short_run), "--out", str(tmp_path)], "is a directory"),
    ]
    for argv, message in cases:
        assert main(["animate", *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err


def test_animate_two_runs_overlaid(short_run, tmp_path, capsys):
    out = tmp_path / "both.html"
    assert main(["animate", str(short_run), str(short_run), "--overlay", "--out",
                 str(out)]) == 0
    data = _page_data(out.read_text())
    assert data["layout"] == "overlay" and len(data["runs"]) == 2
    assert "animation in" in capsys.readouterr().out
    with pytest.raises(ValueError, match="layout must be one of side, overlay"):
        animation_html(data["runs"], layout="stacked")


def test_report_html_survives_a_run_it_cannot_animate(short_run, tmp_path):
    study = tmp_path / "study"
    records = []
    for name in ("good", "empty"):
        shutil.copytree(short_run, study / name)
        rec = json.loads((study / name / "summary.json").read_text()) | {"scenario": name}
        records.append(rec)
        (study / name / "animation.html").unlink()
        refresh_manifest(study / name)  # the page is written again below
    log = study / "empty" / "result.parquet"  # a run stopped before its first sample
    pq.write_table(pq.read_table(log).slice(0, 0), log)
    # Changed behind its manifest's back, the log is refused, naming the file ...
    page = write_report_html(study, records, {"a check": False}).read_text()
    assert f"No animation: ManifestError: {log}: " in page
    # ... and listed again (as a run that wrote it would), it is read and found empty.
    refresh_manifest(study / "empty")
    page = write_report_html(study, records, {"a check": False}).read_text()
    assert "No animation: ValueError: the run has no samples to animate" in page
    assert "data-src='good/animation.html'" in page and (study / "good/animation.html").is_file()
    assert "Checks: FAILED (0/1)" in page and "FAIL: a check" in page
    assert (study / "three.min.js").is_file()
