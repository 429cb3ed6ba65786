"""Verify before trusting: every reader of a run folder (Result.load, animate, the report)
and every --resume checks the files against their manifest (size, SHA-256, the manifest's
own checksum) and refuses, naming the file; a run's content hash covers the files it reads
(the URDF), so an edited robot is computed again. As a hostile user would try it: a bit
flipped in the middle of each file, each file truncated, a forged row."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cosim.cli import main
from cosim.results.outputs import MANIFEST, ManifestError, read_manifest, verify
from cosim.results.result import Result
from cosim.runner import run_scenario
from cosim.scenario import load
from cosim.studies.study import run_study
from cosim.studies.sweep import run_sweep
from cosim.studies.thesis import THESIS_CASES

# What `soacosim run --out DIR` writes (with the figures): every one of them is damaged
# below. The test fails when the folder gains a file this list does not name.
RUN_FILES = ["errors.png", "manifest.json", "metadata.json", "result.parquet",
             "summary.json", "torques.png", "tracking.png"]


def flip_middle_bit(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


DAMAGE = {"flip": flip_middle_bit, "truncate": truncate}


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify") / "run"
    sc = load("joint_ctc_x1").with_changes(master={"duration": 0.2})
    run_scenario(sc, out, plot=True, progress=False)
    return out


def test_the_damaged_files_are_every_file_of_a_run_folder(run_folder):
    files = sorted(p.relative_to(run_folder).as_posix() for p in run_folder.rglob("*")
                   if p.is_file())
    assert set(files) <= set(RUN_FILES) and {"result.parquet", "metadata.json",
                                             "summary.json", "manifest.json"} <= set(files)
    assert verify(run_folder)
    Result.load(run_folder)  # intact: read


@pytest.mark.parametrize("damage", sorted(DAMAGE))
@pytest.mark.parametrize("name", RUN_FILES)
def test_result_load_refuses_a_damaged_file_naming_it(run_folder, tmp_path, name, damage):
    if not (run_folder / name).is_file():
        pytest.skip(f"this build writes no {name}")
    d = tmp_path / "run"
    shutil.copytree(run_folder, d)
    DAMAGE[damage](d / name)
    with pytest.raises(ManifestError, match=re.escape(str(d / name))):
        Result.load(d)
    assert not verify(d)
    # the explicit escape reads what is there (when it can be read at all)
    if name not in ("result.parquet", "metadata.json"):
        assert Result.load(d, verify=False).time.size == 201


def test_result_load_refuses_a_missing_manifest_and_an_unlisted_file(run_folder, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(run_folder, d)
    shutil.copy(d / "result.parquet", d / "result.csv")  # not written by the run
    with pytest.raises(ManifestError, match=r"result\.csv: not listed in .*manifest\.json"):
        Result.load(d, format="csv")
    (d / MANIFEST).unlink()
    with pytest.raises(ManifestError, match=r"manifest\.json: missing.*verify=False"):
        Result.load(d)
    assert Result.load(d, verify=False).time.size == 201


def test_a_failed_run_is_read_only_as_partial(run_folder, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(run_folder, d)
    man = read_manifest(d)
    from cosim.results.outputs import write_manifest

    write_manifest(d, status="failed", started=man["started"], error="boom")
    with pytest.raises(ManifestError, match=r"status 'failed'.*boom.*partial=True"):
        Result.load(d)
    assert Result.load(d, partial=True).time.size == 201


def test_animate_refuses_a_flipped_log_and_no_verify_is_the_escape(run_folder, tmp_path,
                                                                    capsys):
    d = tmp_path / "run"
    shutil.copytree(run_folder, d)
    flip_middle_bit(d / "summary.json")
    assert main(["animate", str(d)]) == 2
    err = capsys.readouterr().err
    assert f"{d / 'summary.json'}: its SHA-256 differs" in err and "--no-verify" in err
    assert "Traceback" not in err and not (d / "animation.html").exists()
    assert main(["animate", str(d), "--no-verify"]) == 0
    assert (d / "animation.html").is_file()


# ------------------------------------------------------------------ study --resume

STUDY_CASES = THESIS_CASES[:5]  # four damaged, one intact


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_study_resume_recomputes_each_damaged_run_and_keeps_the_intact_one(tmp_path, damage):
    out = tmp_path / "study"
    run_study(out, jobs=1, plot=False, cases=STUDY_CASES, duration=0.1, echo=lambda s: None)
    victims = dict(zip(STUDY_CASES, ["result.parquet", "metadata.json", "summary.json",
                                      "manifest.json"], strict=False))
    for case, name in victims.items():
        DAMAGE[damage](out / case / name)
    if damage == "truncate":  # the study's own manifest too: recovered from the run folders
        truncate(out / MANIFEST)
    lines: list[str] = []
    res = run_study(out, jobs=1, plot=False, cases=STUDY_CASES, duration=0.1, resume=True,
                    echo=lines.append)
    text = "\n".join(lines)
    for case, name in victims.items():
        assert str(out / case / name) in text, text
    assert "resume: 1 of 5 runs complete and verified, 4 to compute" in text
    assert res["reused"] == [STUDY_CASES[4]] and sorted(res["computed"]) == sorted(victims)
    assert "--overwrite" not in text
    if damage == "truncate":
        assert f"{out / MANIFEST}: damaged or truncated" in text
    assert all(verify(out / c) for c in STUDY_CASES) and res["status"] == "complete"


def test_study_resume_in_a_folder_that_is_no_study_names_it_without_overwrite(tmp_path):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    with pytest.raises(OSError, match=r"manifest\.json: missing.*no run folders") as info:
        run_study(out, jobs=1, plot=False, cases=STUDY_CASES[:1], duration=0.1, resume=True,
                  echo=lambda s: None)
    assert "--overwrite" not in str(info.value) and (out / "mine.txt").exists()


# ------------------------------------------------------------------ sweep --resume

SWEEP = """
base = "{base}"
name = "v"
[set]
"master.duration" = 0.1
[grid]
"controller.kp" = [100.0, 120.0]
"""


def _sweep(tmp_path: Path, base: str = "joint_ctc_x1") -> Path:
    p = tmp_path / "v.toml"
    p.write_text(SWEEP.format(base=base))
    return p


def test_sweep_resume_refuses_a_forged_row(tmp_path):
    sw, out = _sweep(tmp_path), tmp_path / "out"
    run_sweep(sw, out, workers=1, plot=False, echo=lambda s: None)
    table = pq.read_table(out / "results.parquet")
    true = table.column("rms_error_rad").to_pylist()
    forged = table.set_column(table.schema.get_field_index("rms_error_rad"),
                              "rms_error_rad", pa.array([1e-12, true[1]]))
    pq.write_table(forged, out / "results.parquet")
    lines: list[str] = []
    res = run_sweep(sw, out, workers=1, plot=False, resume=True, echo=lines.append)
    text = "\n".join(lines)
    assert f"{out / 'results.parquet'}: its SHA-256 differs" in text, text
    assert "resume: 0 of 2 runs complete, 2 to compute" in text
    assert res["reused"] == 0 and res["computed"] == 2
    assert pq.read_table(out / "results.parquet").column("rms_error_rad").to_pylist() == true
    # the new file is listed: a second resume reuses both rows
    lines.clear()
    assert run_sweep(sw, out, workers=1, plot=False, resume=True,
                     echo=lines.append)["reused"] == 2


def test_sweep_resume_recomputes_the_runs_of_an_edited_urdf(tmp_path):
    from plant import Robot
    from plant.urdf import write_urdf

    urdf = write_urdf(Robot.irb6620(), tmp_path / "robot.urdf")
    base = tmp_path / "urdf_ctc.toml"
    base.write_text('name = "urdf_ctc"\n[robot]\nmodel = "urdf"\nurdf = "robot.urdf"\n')
    sw, out = _sweep(tmp_path, base.name), tmp_path / "out"
    run_sweep(sw, out, workers=1, plot=False, echo=lambda s: None)
    lines: list[str] = []
    assert run_sweep(sw, out, workers=1, plot=False, resume=True,
                     echo=lines.append)["reused"] == 2
    text = urdf.read_text()
    masses = re.findall(r'<mass value="([^"]+)"', text)
    heavy = next(m for m in masses if float(m) > 1.0)
    urdf.write_text(text.replace(f'<mass value="{heavy}"',
                                 f'<mass value="{float(heavy) * 1.5!r}"', 1))
    lines.clear()
    res = run_sweep(sw, out, workers=1, plot=False, resume=True, echo=lines.append)
    assert "resume: 0 of 2 runs complete, 2 to compute" in "\n".join(lines)
    assert res["reused"] == 0 and res["computed"] == 2
    assert read_manifest(out)["status"] == "complete"
