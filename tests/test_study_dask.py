"""The thesis study on the Dask pool (issue 9 item 2, issue 14 item 6), on real
processes: kill -9 of one worker mid-study (its run retried, the others unharmed, the summary
complete), SIGINT to `soacosim thesis --jobs 2` then --resume (only the unfinished runs are
computed), a reused folder refused, --overwrite replacing it whole.

"Bit for bit": summary.json of the resumed study equals the uninterrupted one's byte for
byte once each record's `wall_time_s` (how long that run took on this machine) is removed;
every other field (RMS, max error, final masses, ...) is compared exactly."""

from __future__ import annotations

import json
import re
import signal

import pytest
from dask_helpers import dask_cluster, kill9, run_cli, soacosim, spawned_workers, wait_until

from cosim.outputs import read_manifest, verify
from cosim.study import run_study
from cosim.thesis import THESIS_CASES

ARGS = ("--jobs", "2", "--duration", "0.2", "--no-plots", "--thesis-only",
        "--dashboard-address", ":0")


def _complete(out):
    man = read_manifest(out)
    return [] if man is None else [r["name"] for r in man.get("runs", [])
                                   if r["status"] == "complete"]


def _summary_without_wall_time(out):
    recs = json.loads((out / "summary.json").read_text())
    for r in recs:
        r.pop("wall_time_s")
    return json.dumps(recs, indent=1)


@pytest.fixture(scope="module")
def killed_worker_study(tmp_path_factory):
    """The study with one worker killed (kill -9) after its first runs."""
    out = tmp_path_factory.mktemp("thesis") / "ref"
    p = soacosim("thesis", "--out", str(out), *ARGS)
    wait_until(lambda: len(_complete(out)) >= 2, 180, "2 runs complete", p)
    victim = spawned_workers(p.pid)[0]
    kill9(victim)
    stdout, stderr = p.communicate(timeout=300)
    return out, p.returncode, stdout, stderr, victim.pid


def test_killed_worker_run_retried_others_unharmed(killed_worker_study):
    out, rc, stdout, stderr, pid = killed_worker_study
    assert rc in (0, 1), stderr  # 1 only if a check of the 0.2 s runs fails: not a crash
    assert "Traceback" not in stderr and "BrokenProcessPool" not in stderr
    assert re.search(rf"worker \S+ \(tcp://\S+, pid {pid}\) died", stdout), stdout
    # killed between two runs it holds none; mid-run, that run is named and retried
    m = re.search(rf"pid {pid}\) died while running (\S+); Dask retries it", stdout)
    killed_run = m.group(1) if m else THESIS_CASES[0]
    man = read_manifest(out)
    assert man["status"] == "complete"
    assert [r["name"] for r in man["runs"]] == THESIS_CASES
    assert all(r["status"] == "complete" for r in man["runs"])
    assert all(verify(out / name) for name in THESIS_CASES)
    recs = json.loads((out / "summary.json").read_text())
    assert [r["scenario"] for r in recs] == THESIS_CASES and killed_run in THESIS_CASES
    assert stdout.count(f"] {killed_run}: rms error") == 1  # reported once, when it ended
    assert not list(out.glob(".*tmp*"))


def test_sigint_then_resume_equals_uninterrupted(killed_worker_study, tmp_path):
    ref = killed_worker_study[0]
    out = tmp_path / "int"
    p = soacosim("thesis", "--out", str(out), *ARGS)
    wait_until(lambda: len(_complete(out)) >= 3, 180, "3 runs complete", p)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    assert "continue with --resume" in stderr
    man = read_manifest(out)
    assert man["status"] == "interrupted" and len(man["runs"]) == len(THESIS_CASES)
    done = [r["name"] for r in man["runs"] if r["status"] == "complete"]
    assert 3 <= len(done) < len(THESIS_CASES)
    assert all(r["status"] == "interrupted" for r in man["runs"] if r["name"] not in done)
    assert all(verify(out / n) for n in done)
    assert [r["scenario"] for r in json.loads((out / "summary.json").read_text())] == [
        n for n in THESIS_CASES if n in done]  # the top-level summary of what finished
    assert "## Not complete" in (out / "report.md").read_text()
    assert not list(out.glob(".*tmp*"))

    r = run_cli("thesis", "--out", str(out), *ARGS[:-2])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--overwrite" in r.stderr and "--resume" in r.stderr and "Traceback" not in r.stderr

    r = run_cli("thesis", "--out", str(out), "--resume", *ARGS)
    assert r.returncode in (0, 1), r.stderr
    # Every run listed complete is reused, and so is one whose folder finished during the
    # shutdown (its own manifest says complete and holds its hash).
    found = re.search(rf"resume: (\d+) of {len(THESIS_CASES)} runs complete and verified",
                      r.stdout)
    assert found and int(found.group(1)) >= len(done), r.stdout
    reused = int(found.group(1))
    assert f"computed {len(THESIS_CASES) - reused}, reused {reused}" in r.stdout
    assert read_manifest(out)["status"] == "complete"
    assert _summary_without_wall_time(out) == _summary_without_wall_time(ref)


def test_thesis_on_an_existing_cluster_equals_local(killed_worker_study, tmp_path):
    """`soacosim thesis --scheduler ADDR` on a separately started `dask scheduler` with two
    `dask worker` processes: the same summary as the local cluster's, run by those workers."""
    ref = killed_worker_study[0]
    out = tmp_path / "ext"
    with dask_cluster(2) as (addr, procs):
        r = run_cli("thesis", "--out", str(out), "--scheduler", addr, *ARGS[2:-2])
    assert r.returncode in (0, 1), r.stderr
    assert "Traceback" not in r.stderr
    assert f"scheduler {addr}" in r.stdout
    assert read_manifest(out)["status"] == "complete"
    assert _summary_without_wall_time(out) == _summary_without_wall_time(ref)
    assert "local cluster" not in r.stdout


def test_resume_verifies_run_folders_and_overwrite_replaces_whole(tmp_path):
    out = tmp_path / "s"
    cases = ["joint_ctc_x1", "joint_actc_x1"]
    kw = dict(jobs=1, plot=False, cases=cases, duration=0.1, echo=lambda s: None,
              dashboard_address=":0")
    first = run_study(out, **kw)
    assert first["computed"] == cases
    again = run_study(out, resume=True, **kw)
    assert again["computed"] == [] and again["reused"] == cases
    # a run folder whose files no longer match its manifest is computed again
    with open(out / "joint_actc_x1" / "summary.json", "a") as fh:
        fh.write(" ")
    again = run_study(out, resume=True, **kw)
    assert again["computed"] == ["joint_actc_x1"]
    # a changed scenario (another duration: another content hash) is computed again
    changed = run_study(out, resume=True, **{**kw, "duration": 0.12})
    assert changed["computed"] == cases
    (out / "stale.txt").write_text("from an earlier study")
    run_study(out, overwrite=True, **{**kw, "cases": cases[:1]})
    assert not (out / "stale.txt").exists() and not (out / "joint_actc_x1").exists()
    assert [r["name"] for r in read_manifest(out)["runs"]] == cases[:1]


def test_worker_memo_of_the_ellipse_preset_and_the_guard_gives_the_same_floats():
    """A study's worker builds the preset ellipse (401 IK nodes) and an adaptive run's
    stability guard once per robot and settings (cosim/scenario/trajectory.py and
    controllers.py): a hit gives exactly
    what computing again gives, in a block of its own."""
    import numpy as np

    import controllers as ctl
    from cosim import scenario as S
    from cosim.scenario import controllers as C
    from cosim.scenario import robots as R
    from cosim.scenario import trajectory as T

    sc = S.load("ellipse_actc_x1.5")
    robot = S.robot_of(sc)
    fresh = ctl.EllipseTrajectory.irb6620_default(robot)
    first, again = T._ellipse_preset(robot), T._ellipse_preset(robot)
    times = np.linspace(0.0, 8.0, 97)
    for a, b, c in zip(fresh.sample(times), first.sample(times), again.sample(times),
                       strict=True):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    assert first is not again and first.outputs(0.0, {})["q_d"] is not again._q
    assert again._robot is robot
    # another robot (other masses) is another key
    assert R._robot_key(robot.scaled(1.5)) != R._robot_key(robot)
    traj = S.make_trajectory(sc, robot)
    kp, kv = np.full(6, 100.0), np.full(6, 20.0)
    plant = S.plant_robot(sc, robot)
    times = np.linspace(0.0, sc["master"]["duration"], C.GUARD_SAMPLES)
    want = ctl.sampled_gain_limit(plant, kp, kv, 500.0, zip(*traj.sample(times), strict=True),
                                  sc["master"]["step"])
    C._GUARDS.clear()
    assert C._gain_guard(sc, plant, kp, kv, 500.0, traj, "t") == want
    (key,) = C._GUARDS
    C._GUARDS[key] = 0.5 * want  # a hit returns the memo's value, not a new one
    assert C._gain_guard(sc, plant, kp, kv, 500.0, traj, "t") == 0.5 * want


def test_inertial_flag_adds_the_inertial_runs_after_their_peers(tmp_path):
    """`soacosim thesis --inertial`: the ten inertial runs after the full study (their
    masses-only peers are the recommended runs); refused, before --out exists, where the
    peers would be missing."""
    from cosim.study import study_cases
    from cosim.thesis import INERTIAL_CASES, INERTIAL_PEERS, RECOMMENDED_CASES

    full = study_cases()
    assert study_cases(inertial=True) == full + INERTIAL_CASES
    for case in INERTIAL_CASES:
        for ctrl, peer in INERTIAL_PEERS.items():
            if f"_{ctrl}_" in case:
                assert case.replace(f"_{ctrl}_", f"_{peer}_") in RECOMMENDED_CASES
    out = tmp_path / "study"
    res = run_cli("thesis", "--inertial", "--thesis-only", "--out", str(out))
    assert res.returncode == 2 and "--inertial" in res.stderr and not out.exists()
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
