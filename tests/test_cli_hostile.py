"""Every subcommand driven with bad arguments, each in its own `soacosim` process: exit code
2, exactly one line on stderr that names the bad value, no traceback, no output folder
created (issue 9, item 8).

To cover a new option, add a row to BAD: (id, the arguments, a text the error line must
contain). Placeholders in braces are files made by the `files` fixture below.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import fmu

SOACOSIM = str(Path(sys.executable).with_name("soacosim"))

# (id, arguments, text the one stderr line must contain)
BAD: list[tuple[str, str, str]] = [
    # run
    ("run-no-args", "run", "--out"),
    ("run-missing-file", "run {missing_toml} --out {out}", "missing.toml"),
    ("run-directory-as-scenario", "run {dir} --out {out}", "dir"),
    ("run-truncated-toml", "run {truncated_toml} --out {out}", "truncated.toml"),
    ("run-ignored-field", "run {ignored_toml} --out {out}", "[controller].gamma"),
    ("run-out-is-a-file", "run joint_ctc_x1 --out {file}", "--out"),
    ("run-garbage-fmu-scenario", "run {garbage_fmu_toml} --out {out}", "garbage.fmu"),
    # thesis
    ("thesis-no-out", "thesis", "--out"),
    ("thesis-jobs-zero", "thesis --out {out} --jobs 0", "--jobs"),
    ("thesis-jobs-negative", "thesis --out {out} --jobs -2", "--jobs"),
    ("thesis-jobs-text", "thesis --out {out} --jobs two", "--jobs"),
    ("thesis-out-is-a-file", "thesis --out {file}", "--out"),
    ("thesis-scheduler-not-an-address", "thesis --out {out} --scheduler nowhere", "--scheduler"),
    ("sweep-scheduler-not-an-address", "sweep robustness_mass --out {out} --scheduler nowhere",
     "--scheduler"),
    # diagram
    ("diagram-no-args", "diagram", "scenario"),
    ("diagram-missing-file", "diagram {missing_toml}", "missing.toml"),
    ("diagram-directory", "diagram {dir}", "dir"),
    ("diagram-truncated-toml", "diagram {truncated_toml}", "truncated.toml"),
    ("diagram-ignored-field", "diagram {ignored_toml}", "[controller].gamma"),
    ("diagram-garbage-fmu", "diagram {garbage_fmu_toml}", "garbage.fmu"),
    ("diagram-unknown-flag", "diagram joint_ctc_x1 --dott", "--dott"),
    # fmu build
    ("fmu-no-subcommand", "fmu", "fmu"),
    ("fmu-build-no-out", "fmu build", "--out"),
    ("fmu-build-missing-urdf", "fmu build --urdf {missing_urdf} --out {out_fmu}", "missing.urdf"),
    ("fmu-build-directory-urdf", "fmu build --urdf {dir} --out {out_fmu}", "dir"),
    ("fmu-build-garbage-urdf", "fmu build --urdf {garbage_urdf} --out {out_fmu}",
     "garbage.urdf"),
    ("fmu-build-q0-text", "fmu build --out {out_fmu} --q0 a,b", "--q0"),
    ("fmu-build-q0-count", "fmu build --out {out_fmu} --q0 0,1", "--q0"),
    ("fmu-build-q0-nan", "fmu build --out {out_fmu} --q0 0,0,nan,0,0,0", "--q0"),
    ("fmu-build-h-negative", "fmu build --out {out_fmu} --h-internal -1", "--h-internal"),
    ("fmu-build-h-zero", "fmu build --out {out_fmu} --h-internal 0", "--h-internal"),
    ("fmu-build-h-nan", "fmu build --out {out_fmu} --h-internal nan", "--h-internal"),
    ("fmu-build-h-inf", "fmu build --out {out_fmu} --h-internal inf", "--h-internal"),
    ("fmu-build-out-is-a-directory", "fmu build --out {dir}", "--out"),
    ("fmu-build-robot-unknown", "fmu build --robot kuka --out {out_fmu}", "--robot"),
    # fmu info
    ("fmu-info-garbage", "fmu info {garbage_fmu}", "garbage.fmu"),
    ("fmu-info-missing", "fmu info {missing_fmu}", "missing.fmu"),
    ("fmu-info-directory", "fmu info {dir}", "dir"),
    ("fmu-info-empty-file", "fmu info {empty_fmu}", "empty.fmu"),
    ("fmu-info-zip-without-description", "fmu info {nomd_fmu}", "nomd.fmu"),
    ("fmu-info-bad-causality", "fmu info {fmu} --causality both", "--causality"),
    # fmu validate
    ("fmu-validate-garbage", "fmu validate {garbage_fmu}", "garbage.fmu"),
    ("fmu-validate-missing", "fmu validate {missing_fmu}", "missing.fmu"),
    ("fmu-validate-step-negative", "fmu validate {fmu} --step -1", "--step"),
    ("fmu-validate-step-zero", "fmu validate {fmu} --step 0", "--step"),
    ("fmu-validate-step-nan", "fmu validate {fmu} --step nan", "--step"),
    ("fmu-validate-step-text", "fmu validate {fmu} --step fast", "--step"),
    ("fmu-validate-stop-inf", "fmu validate {fmu} --stop-time inf", "--stop-time"),
    ("fmu-validate-stop-negative", "fmu validate {fmu} --stop-time -0.1", "--stop-time"),
    ("fmu-validate-step-above-stop", "fmu validate {fmu} --step 1 --stop-time 0.1", "--step"),
    # analyze
    ("analyze-no-out", "analyze", "--out"),
    ("analyze-ts-zero", "analyze --ts 0 --out {out}", "--ts"),
    ("analyze-ts-negative", "analyze --ts -0.001 --out {out}", "--ts"),
    ("analyze-ts-nan", "analyze --ts nan --out {out}", "--ts"),
    ("analyze-ts-inf", "analyze --ts inf --out {out}", "--ts"),
    ("analyze-kp-text", "analyze --kp big --out {out}", "--kp"),
    ("analyze-kp-nan", "analyze --kp nan --out {out}", "--kp"),
    ("analyze-kp-count", "analyze --kp 1,2 --out {out}", "--kp"),
    ("analyze-delay-negative", "analyze --delay -1 --out {out}", "--delay"),
    ("analyze-delay-text", "analyze --delay 1.5 --out {out}", "--delay"),
    ("analyze-alpha-zero", "analyze --alpha 0 --out {out}", "--alpha"),
    ("analyze-alpha-inf", "analyze --alpha inf --out {out}", "--alpha"),
    ("analyze-q-count", "analyze --q 0,1 --out {out}", "--q"),
    ("analyze-q-nan", "analyze --q 0,nan,0,0,0,0 --out {out}", "--q"),
    ("analyze-q-outside-range", "analyze --q 0,9,0,0,0,0 --out {out}", "--q"),
    ("analyze-step-negative", "analyze --step -0.01 --out {out}", "--step"),
    ("analyze-step-nan", "analyze --step nan --out {out}", "--step"),
    ("analyze-duration-zero", "analyze --duration 0 --out {out}", "--duration"),
    ("analyze-duration-nan", "analyze --duration nan --out {out}", "--duration"),
    ("analyze-duration-below-ts", "analyze --duration 0.0005 --out {out}", "--duration"),
    ("analyze-fmu-garbage", "analyze --fmu {garbage_fmu} --out {out}", "garbage.fmu"),
    ("analyze-fmu-missing", "analyze --fmu {missing_fmu} --out {out}", "missing.fmu"),
    ("analyze-fmu-directory", "analyze --fmu {dir} --out {out}", "dir"),
    ("analyze-missing-scenario", "analyze {missing_toml} --out {out}", "missing.toml"),
    ("analyze-truncated-toml", "analyze {truncated_toml} --out {out}", "truncated.toml"),
    ("analyze-out-is-a-file", "analyze --out {file}", "--out"),
    # top level
    ("unknown-command", "simulate", "simulate"),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("hostile")
    (d / "dir").mkdir()
    (d / "file").write_text("not a folder\n")
    (d / "garbage.fmu").write_bytes(b"this is not a zip file\n")
    (d / "empty.fmu").write_bytes(b"")
    with zipfile.ZipFile(d / "nomd.fmu", "w") as z:
        z.writestr("resources/readme.txt", "no modelDescription.xml here")
    (d / "garbage.urdf").write_text("<robot name='x'><link name='a'>")
    (d / "truncated.toml").write_text('[controller]\ntype = "ct')
    (d / "ignored.toml").write_text('[controller]\ntype = "ctc"\ngamma = 5.0\n')
    (d / "garbage_fmu.toml").write_text('[plant]\nfmu = "garbage.fmu"\n'
                                        '[master]\nduration = 0.01\n')
    return {
        "dir": str(d / "dir"), "file": str(d / "file"), "missing": str(d / "missing"),
        "missing_toml": str(d / "missing.toml"), "missing_urdf": str(d / "missing.urdf"),
        "missing_fmu": str(d / "missing.fmu"), "garbage_fmu": str(d / "garbage.fmu"),
        "empty_fmu": str(d / "empty.fmu"), "nomd_fmu": str(d / "nomd.fmu"),
        "garbage_urdf": str(d / "garbage.urdf"), "truncated_toml": str(d / "truncated.toml"),
        "ignored_toml": str(d / "ignored.toml"),
        "garbage_fmu_toml": str(d / "garbage_fmu.toml"), "fmu": str(fmu.default_fmu()),
        "root": str(d),
    }


def _run(case: tuple[str, str, str], files: dict[str, str]) -> dict:
    ident, args, _ = case
    out = Path(files["root"]) / "out" / ident
    values = {**files, "out": str(out), "out_fmu": str(out) + ".fmu"}
    argv = [a.format(**values) for a in args.split()]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([SOACOSIM, *argv], capture_output=True, text=True, timeout=300,
                          cwd=files["root"], env=env)
    return {"rc": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr,
            "created": [str(p) for p in (out, Path(str(out) + ".fmu")) if p.exists()],
            "argv": argv}


@pytest.fixture(scope="module")
def outcomes(files) -> dict[str, dict]:
    # The processes are independent: run a few at a time to keep the wall time down.
    with ThreadPoolExecutor(max_workers=3) as pool:
        results = pool.map(lambda c: _run(c, files), BAD)
        return {case[0]: r for case, r in zip(BAD, results, strict=True)}


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_argument_is_one_line_rc_2_no_traceback(case, outcomes):
    ident, _, names = case
    r = outcomes[ident]
    report = json.dumps(r, indent=1)
    assert "Traceback" not in r["stderr"] + r["stdout"], report
    assert r["rc"] == 2, report
    lines = r["stderr"].strip().splitlines()
    assert len(lines) == 1, report
    assert names in lines[0], report
    assert not r["created"], report


def test_degenerate_analysis_says_unstable(tmp_path):
    """--ts 1 is legal but the sampled loop is unstable: the result says so, no crash."""
    out = tmp_path / "slow"
    proc = subprocess.run([SOACOSIM, "analyze", "--ts", "1", "--out", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "UNSTABLE" in proc.stdout
    res = json.loads((out / "analysis.json").read_text())
    assert res["mimo"]["sampled_stable"] is False
    assert all(not j["sampled"]["stable"] for j in res["joints"])
    assert res["step"] is None
    assert any("UNSTABLE" in f for f in res["flags"])


# ------------------------------------------------------------------ pages a name cannot break
# A scenario's name and description, and a URDF's mesh names, are the user's: the 3D page
# stays a page (its data JSON escaped for a <script>, its template filled in one pass), and
# only meshes inside the robot's own folder are read into it.

HOSTILE_NAME = "x<!--<script>@APP@"


def test_a_name_that_opens_a_script_comment_renders_and_animates(tmp_path, browser):
    import time

    from browser_helpers import console_errors, open_page

    sc = tmp_path / "hostile.toml"
    sc.write_text(f'name = "{HOSTILE_NAME}"\n'
                  'description = "</script><!-- \\u2028 \\u2029 @DATA@ & <b>"\n'
                  '[master]\nduration = 0.4\n')
    out = tmp_path / "run"
    from cosim.cli import main

    assert main(["run", str(sc), "--out", str(out), "--quiet", "--animate"]) == 0
    page = (out / "animation.html").read_text()
    assert page.count("<!--") == 0 and page.count("</script>") == 3
    open_page(browser, out / "animation.html")
    assert browser.title == HOSTILE_NAME
    times = browser.execute_script("return window.soacosim.times")
    assert len(times) > 2
    assert browser.execute_script("return window.soacosim.runs[0].name") == HOSTILE_NAME
    browser.execute_script("window.soacosim.setTime(0); window.soacosim.play()")
    time.sleep(0.5)
    assert browser.execute_script("return window.soacosim.time()") > 0  # it animates
    browser.execute_script("window.soacosim.pause()")
    assert console_errors(browser) == []


def test_meshes_outside_the_robot_folder_are_not_embedded(tmp_path, capsys):
    import re

    import trimesh

    from cosim.cli import main
    from plant import Robot
    from plant.urdf import write_urdf

    robot_dir = tmp_path / "robot"
    robot_dir.mkdir()
    trimesh.creation.box((0.1, 0.2, 0.3)).export(robot_dir / "inside.stl")
    outside = trimesh.creation.icosphere(2)
    outside.export(tmp_path / "outside.stl")  # beside the robot's folder, not in it
    urdf = write_urdf(Robot.irb6620(), robot_dir / "robot.urdf")
    names = ["inside.stl", "../outside.stl", str(tmp_path / "outside.stl"),
             "package://../outside.stl"]
    visuals = "".join(f'<visual><geometry><mesh filename="{n}"/></geometry></visual>'
                      for n in names)
    urdf.write_text(urdf.read_text().replace('<link name="lower_arm">',
                                             f'<link name="lower_arm">{visuals}', 1))
    sc = robot_dir / "s.toml"
    sc.write_text('name = "meshes"\n[robot]\nmodel = "urdf"\nurdf = "robot.urdf"\n'
                  '[master]\nduration = 0.1\n')
    out = tmp_path / "run"
    assert main(["run", str(sc), "--out", str(out), "--quiet", "--animate"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for n in names[1:]:  # each one skipped, named in a warning
        assert re.search(rf"warning: .*mesh {re.escape(repr(n))}: .*(outside|not a package)"
                         r".*skipped", err), err
    page = (out / "animation.html").read_text()
    data = json.loads(re.search(r'id="soacosim-data">(.*?)</script>', page, re.S).group(1))
    assert [m["faces"] for m in data["meshes"]] == [12]  # the inside box only
    assert len(outside.faces) != 12


# ---------------------------------------------------------------- FMUs with bad start
# values or a broken description: `soacosim run` and `soacosim fmu validate` print the
# FMU's own one-line reason (or the variable a parse error is on), never a traceback.

def _bad_fmu(tmp_path: Path, fmi: int, edit) -> Path:
    from test_fmu_errors import edited_fmu

    return edited_fmu(fmu.default_fmu(fmi=fmi), tmp_path / f"bad{fmi}.fmu",
                      "modelDescription.xml", edit)


def _start(name: str, value: str):
    from test_fmu_errors import with_start

    return with_start(name, value)


def _run_plant(tmp_path: Path, path: Path) -> subprocess.CompletedProcess:
    """`soacosim run` of a 50 ms CTC scenario whose [plant] is the FMU at `path`."""
    scenario = tmp_path / "plant.toml"
    scenario.write_text(f'name = "plant_fmu"\n[robot]\nmodel = "irb6620"\n[plant]\n'
                        f'fmu = "{path.name}"\n[trajectory]\ntype = "sines"\n'
                        'preset = "irb6620"\n[controller]\ntype = "ctc"\n'
                        '[master]\nstep = 0.001\nduration = 0.05\n')
    return subprocess.run([SOACOSIM, "run", str(scenario), "--out", str(tmp_path / "out"),
                           "--quiet"], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path)


FMU_CASES = [  # (id, fmi, edit, what the one line names, exits of run and validate)
    ("h_internal-2", 2, _start("h_internal", "-1"), "h_internal = -1", (2, 1)),
    ("nan-2", 2, _start("link[2].mass", "NaN"), "link[2].mass = nan", (2, 1)),
    ("range_policy-3", 3, _start("range_policy", "7"), "range_policy = 7", (2, 1)),
    ("q0x3-3", 3, _start("q0", "0 0 0"), "'q0' has 3 start values", (2, 1)),
    ("q0x8-3", 3, _start("q0", "0 0 0 0 0 0 0 0"), "'q0' has 8 start values", (2, 1)),
    ("not-a-number-2", 2, _start("link[2].mass", "abc"), "'link[2].mass'", (2, 1)),
    ("not-a-number-3", 3, _start("h_internal", "abc"), "'h_internal'", (2, 1)),
    ("malformed-2", 2, lambda t: t.replace("</fmiModelDescription>", ""),
     "not well-formed XML", (2, 1)),
]


@pytest.mark.parametrize("case", FMU_CASES, ids=[c[0] for c in FMU_CASES])
def test_bad_fmu_is_one_line_through_run_and_validate(tmp_path, case):
    ident, fmi, edit, names, (rc_run, rc_validate) = case
    path = _bad_fmu(tmp_path, fmi, edit)
    run = _run_plant(tmp_path, path)
    report = run.stdout + run.stderr
    assert "Traceback" not in report and run.returncode == rc_run, report
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0], report
    assert "failed with status" not in report, report
    val = subprocess.run([SOACOSIM, "fmu", "validate", str(path)], capture_output=True,
                         text=True, timeout=300, cwd=tmp_path)
    report = val.stdout + val.stderr
    assert "Traceback" not in report and val.returncode == rc_validate, report
    problems = [x for x in val.stdout.splitlines() if x.startswith("problem:")]
    assert len(problems) == 1 and names in problems[0], report


def test_failing_run_through_a_bad_fmu_is_exit_1_with_the_fmus_reason(tmp_path):
    """An FMU that accepts its starts but errors in a step (range_policy 3 and a 1 N.m
    torque limit): exit 1, the FMU's reason in one line."""
    def edit(text: str) -> str:
        return _start("tau_max[2]", "1")(_start("range_policy", "3")(text))
    path = _bad_fmu(tmp_path, 2, edit)
    run = _run_plant(tmp_path, path)
    report = run.stdout + run.stderr
    assert "Traceback" not in report and run.returncode == 1, report
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, report
    assert "fmi2DoStep failed: tau[2]" in lines[0] and "tau_max[2] = 1" in lines[0], report


# ------------------------------------------------------------------ no stale state, no hang
# A cluster that cannot be started or reached leaves --out as it found it; a scheduler
# address that is not a Dask scheduler gives one line within a timeout; SIGINT at any moment
# of a study gives exit 130, a manifest marked interrupted and a folder --resume continues.

import contextlib  # noqa: E402
import http.server  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

from dask_helpers import soacosim, spawned_workers, wait_until  # noqa: E402

from cosim.results.outputs import read_manifest, verify  # noqa: E402

STUDY = ("--jobs", "2", "--duration", "0.2", "--thesis-only", "--no-plots")
N_STUDY = 14


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([SOACOSIM, *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "MPLBACKEND": "Agg"})


def _one_line_rc_2(proc: subprocess.CompletedProcess, *names: str) -> str:
    report = proc.stdout + proc.stderr
    assert "Traceback" not in report, report
    assert proc.returncode == 2, report
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, report
    for n in names:
        assert n in lines[0], report
    return lines[0]


@pytest.mark.parametrize("flags,names", [
    (("--scheduler", "tcp://127.0.0.1:1"), ("--scheduler", "127.0.0.1:1", "refused")),
    (("--dashboard-address", "bogus"), ("--dashboard-address", "bogus")),
], ids=["closed-port", "bogus-dashboard"])
def test_failed_cluster_start_leaves_the_folder_as_found(tmp_path, flags, names):
    new = tmp_path / "new"
    _one_line_rc_2(_cli("thesis", "--out", str(new), *STUDY, *flags), *names)
    assert not new.exists()  # so a plain rerun is not refused
    old = tmp_path / "old"
    old.mkdir()
    (old / "keep.txt").write_text("mine\n")
    _one_line_rc_2(_cli("thesis", "--out", str(old), *STUDY, *flags, "--overwrite"), *names)
    assert sorted(p.name for p in old.iterdir()) == ["keep.txt"]
    sweep = tmp_path / "sweep"
    _one_line_rc_2(_cli("sweep", "robustness_mass", "--out", str(sweep), "--no-plots",
                        "--quiet", *flags), *names)
    assert not sweep.exists()  # no journal.jsonl, sweep.toml or manifest.json left


def _garbage_server(port_box: list[int]) -> socket.socket:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    port_box.append(srv.getsockname()[1])

    def serve() -> None:
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            with contextlib.suppress(OSError):
                conn.sendall(os.urandom(4096))
                time.sleep(0.5)
                conn.close()

    threading.Thread(target=serve, daemon=True).start()
    return srv


def test_scheduler_that_is_an_http_server_or_answers_garbage_is_one_line(tmp_path):
    class Quiet(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    http_srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=http_srv.serve_forever, daemon=True).start()
    port: list[int] = []
    garbage = _garbage_server(port)
    try:
        for addr in (f"tcp://127.0.0.1:{http_srv.server_address[1]}",
                     f"tcp://127.0.0.1:{port[0]}"):
            out = tmp_path / addr.rsplit(":", 1)[1]
            t0 = time.monotonic()
            line = _one_line_rc_2(_cli("thesis", "--out", str(out), *STUDY, "--scheduler",
                                       addr, timeout=60), "--scheduler", addr)
            assert time.monotonic() - t0 < 45, "the connection has a timeout"
            assert "EiB" not in line and "allocate" not in line, line
            assert not out.exists()
    finally:
        http_srv.shutdown()
        garbage.close()


def _runs(out: Path) -> list[dict]:
    man = read_manifest(out)
    return [] if man is None else man.get("runs", [])


def _n_complete(out: Path) -> int:
    return sum(r["status"] == "complete" for r in _runs(out))


# (id, the moment to send SIGINT at: a predicate of the process and its --out)
MOMENTS = [
    ("cluster-start", lambda p, out: bool(spawned_workers(p.pid)) and not out.exists()),
    ("first-run", lambda p, out: _n_complete(out) >= 1),
    ("mid-run", lambda p, out: _n_complete(out) >= N_STUDY // 2),
    ("last-run-running", lambda p, out: _n_complete(out) >= N_STUDY - 1),
    ("all-complete-not-exited", lambda p, out: _n_complete(out) == N_STUDY
     and (read_manifest(out) or {}).get("status") == "running"),
]


@pytest.mark.parametrize("moment", MOMENTS, ids=[m[0] for m in MOMENTS])
def test_sigint_at_any_moment_of_a_study_is_130_interrupted_and_resumable(tmp_path, moment):
    ident, when = moment
    out = tmp_path / "study"
    p = soacosim("thesis", "--out", str(out), *STUDY, "--dashboard-address", ":0",
                 env={**os.environ, "MPLBACKEND": "Agg"})
    wait_until(lambda: when(p, out), 180, f"the moment {ident}", p)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    report = f"rc {p.returncode}\n{stdout}\n{stderr}"
    assert p.returncode == 130, report
    assert "Traceback" not in stdout + stderr, report
    assert "continue with --resume" in stderr.strip().splitlines()[-1], report
    man = read_manifest(out)
    assert man is not None and man["status"] == "interrupted", report
    runs = man["runs"]
    assert len(runs) == N_STUDY
    # a run is listed complete exactly when its folder finished (also during the shutdown)
    for r in runs:
        assert (r["status"] == "complete") == verify(out / r["name"]), (r, report)
    done = sum(r["status"] == "complete" for r in runs)
    assert len(json.loads((out / "summary.json").read_text())) == done
    assert f"{done} runs complete" in stderr, report
    again = _cli("thesis", "--out", str(out), *STUDY, "--dashboard-address", ":0",
                 "--resume", timeout=240)
    assert "Traceback" not in again.stdout + again.stderr, again.stderr
    assert f"computed {N_STUDY - done}, reused {done}" in again.stdout, again.stdout
    assert read_manifest(out)["status"] == "complete"


# ------------------------------------------------------------------ messages that name the file
# Damaged or hostile inputs to the later commands: one line on stderr naming the file or
# field (and what to do), exit code 2, nothing created.

import re  # noqa: E402
import shutil  # noqa: E402

SHORT = '[controller]\ntype = "ctc"\n[master]\nduration = 0.05\n'


def _arm_urdf(n: int) -> str:
    """A serial arm of `n` revolute joints (z, then y axes), 0.3 m apart."""
    links = "".join(
        f'<link name="l{i}"><inertial><origin xyz="0 0 0.1"/><mass value="{2.0 + i}"/>'
        f'<inertia ixx="0.05" iyy="0.05" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial>'
        f'</link>' for i in range(1, n + 1))
    joints = "".join(
        f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
        f'<origin xyz="0 0 0.3"/><axis xyz="{"0 0 1" if i == 1 else "0 1 0"}"/>'
        f'<limit lower="-3" upper="3" effort="100" velocity="3"/></joint>'
        for i in range(1, n + 1))
    return f'<robot name="arm{n}"><link name="l0"/>{links}{joints}</robot>\n'


@pytest.fixture(scope="module")
def damaged(tmp_path_factory) -> dict[str, str]:
    """A real run folder and damaged copies of it, a URDF run whose URDF then lost a joint,
    and hostile sweep files."""
    d = tmp_path_factory.mktemp("damaged")
    (d / "short.toml").write_text(SHORT)
    (d / "arm.urdf").write_text(_arm_urdf(3))
    (d / "arm.toml").write_text(
        'name = "arm"\n[plant]\nurdf = "arm.urdf"\n[trajectory]\ntype = "sines"\n'
        'preset = "none"\namplitude = 0.1\nfrequency_hz = 0.5\n[limits]\ntorque = false\n'
        '[master]\nduration = 0.05\n')
    for scen, folder in (("short.toml", "run"), ("arm.toml", "arm")):
        r = subprocess.run([SOACOSIM, "run", scen, "--out", folder, "--quiet"], cwd=d,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    (d / "arm.urdf").write_text(_arm_urdf(2))  # the robot file replaced since the run
    for name, damage in (
            ("truncated_parquet", lambda f: f.joinpath("result.parquet").write_bytes(
                f.joinpath("result.parquet").read_bytes()[:500])),
            ("truncated_metadata", lambda f: f.joinpath("metadata.json").write_text(
                f.joinpath("metadata.json").read_text()[:20])),
            ("listmeta", lambda f: f.joinpath("metadata.json").write_text("[1, 2]\n"))):
        shutil.copytree(d / "run", d / name)
        damage(d / name)
    (d / "binary.toml").write_bytes(b"name = \"x\"\n" + bytes(range(128, 256)) * 4)
    (d / "plot_metric.toml").write_text('name = "p"\nbase = "short.toml"\n[grid]\n'
                                        '"controller.kp" = [100.0, 200.0]\n'
                                        '[plot]\nmetric = "rms_eror_rad"\n')
    (d / "kp_length.toml").write_text('name = "k"\nbase = "short.toml"\n[grid]\n'
                                      '"controller.kp" = [[1.0, 2.0], 100.0]\n')
    return {"root": str(d)}


# (id, arguments, texts the one stderr line must contain); run in the fixture's folder
MESSAGES: list[tuple[str, str, tuple[str, ...]]] = [
    ("sweep-binary-file", "sweep binary.toml --out {out}", ("binary.toml", "UTF-8")),
    # the manifest check names the file first; unchecked, the reader names it too
    ("animate-truncated-parquet", "animate truncated_parquet",
     ("truncated_parquet/result.parquet", "truncated")),
    ("animate-truncated-parquet-unchecked", "animate truncated_parquet --no-verify",
     ("truncated_parquet/result.parquet", "not a readable Parquet log",
      "truncated or damaged")),
    ("animate-truncated-metadata", "animate truncated_metadata",
     ("truncated_metadata/metadata.json", "truncated")),
    ("animate-truncated-metadata-unchecked", "animate truncated_metadata --no-verify",
     ("truncated_metadata/metadata.json", "not valid JSON", "truncated or damaged")),
    ("animate-list-metadata-unchecked", "animate listmeta --no-verify",
     ("listmeta/metadata.json", "holds a JSON list")),
    ("sweep-unknown-plot-metric", "sweep plot_metric.toml --out {out} --quiet",
     ("plot_metric.toml", "[plot] metric", "rms_eror_rad", "did you mean 'rms_error_rad'")),
    ("sweep-grid-kp-length", "sweep kp_length.toml --out {out} --quiet",
     ("kp_length.toml", "[controller].kp needs 1 or 6 values, got 2")),
    ("animate-urdf-changed", "animate arm", ("arm.urdf", "changed since the run")),
    ("run-out-dot", "run short.toml --out . --overwrite", ("--out .", "current directory")),
    ("run-out-proc", "run short.toml --out /proc/x", ("--out /proc/x", "cannot create")),
    ("thesis-out-proc", "thesis --out /proc/x --thesis-only", ("--out /proc/x",
                                                                "cannot create")),
]


@pytest.mark.parametrize("case", MESSAGES, ids=[c[0] for c in MESSAGES])
def test_damaged_input_is_one_line_naming_the_file(case, damaged):
    ident, args, names = case
    root = Path(damaged["root"])
    out = root / "out" / ident
    argv = [a.format(out=out) for a in args.split()]
    r = subprocess.run([SOACOSIM, *argv], capture_output=True, text=True, timeout=300,
                       cwd=root, env={**os.environ, "MPLBACKEND": "Agg"})
    line = _one_line_rc_2(r, *names)
    assert "Traceback" not in line and not out.exists(), line


def test_out_dot_in_an_empty_folder_is_refused_clearly(damaged, tmp_path):
    r = subprocess.run([SOACOSIM, "run", str(Path(damaged["root"]) / "short.toml"), "--out",
                        "."], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    _one_line_rc_2(r, "--out .", "current directory")
    assert not any(tmp_path.iterdir()) and not any(tmp_path.parent.glob(".*tmp-*"))


def test_result_load_names_the_damaged_file(damaged):
    from cosim.results.result import Result, ResultFileError

    root = Path(damaged["root"])
    for folder, name, why in (("truncated_parquet", "result.parquet", "not a readable Parquet"),
                              ("truncated_metadata", "metadata.json", "not valid JSON"),
                              ("listmeta", "metadata.json", "holds a JSON list")):
        with pytest.raises(ResultFileError, match=re.escape(str(root / folder / name))
                           + ".*" + why):
            Result.load(root / folder, verify=False)


def test_overwrite_of_a_symlink_out_leaves_no_stale_file(damaged, tmp_path):
    from cosim.studies.pool import make_study_target

    root = Path(damaged["root"])
    for how in ("run", "study"):
        target = tmp_path / f"target-{how}"
        target.mkdir()
        (target / "keep.txt").write_text("not ours\n")
        link = tmp_path / f"outlink-{how}"
        link.symlink_to(target)
        if how == "run":
            r = subprocess.run([SOACOSIM, "run", str(root / "short.toml"), "--out", str(link),
                                "--overwrite", "--quiet"], capture_output=True, text=True,
                               timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
            assert r.returncode == 0, r.stderr
            assert (link / "result.parquet").is_file()
        else:
            make_study_target(link, overwrite=True)
        assert link.is_dir() and not link.is_symlink()
        assert sorted(p.name for p in target.iterdir()) == ["keep.txt"]  # never followed
        stale = [p.name for p in tmp_path.iterdir() if ".old-" in p.name]
        assert not stale, stale
