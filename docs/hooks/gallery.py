"""The gallery's pictures and pages, made from real runs when the site is built (mkdocs.yml
`hooks:`): a 1 s subset of the thesis study (its summary figure, a run's tracking figure,
its HTML report) and two runs with their 3D animations, the IRB 6620 and the UR5 of
example-robot-data drawn with its meshes.

The runs go to a cache folder keyed by the package version and the content of everything
they are made from (this file, the shipped scenarios they use, the UR5's URDF), built under
a temporary name and renamed when whole, so a second build reuses them once every folder's
manifest verifies (`cosim.results.outputs.verify`); set SOACOSIM_DOCS_CACHE to move it. The
files are added to the site's files under gallery/, so the page's links are checked by
`mkdocs build --strict` like any other.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import shutil
from importlib.metadata import distribution
from pathlib import Path

log = logging.getLogger("mkdocs.hooks.gallery")

DURATION = 1.0  # simulated seconds of every gallery run (the thesis runs 20 s)
STUDY_CASES = ["joint_ctc_x1.5", "joint_actc_x1.5", "joint_actc-recommended_x1.5",
               "joint_slotine-li_x1.5"]
IRB_RUN = "joint_actc-recommended_x1.5"
UR5_SCENARIO = """name = "ur5_sines"
description = "UR5 (example-robot-data) tracking joint sines under computed-torque control"
[plant]
urdf = "{urdf}"
[trajectory]
type = "sines"
preset = "none"
amplitude = 0.5
frequency_hz = 0.5
offset = [0.0, -1.2, 1.2, -1.0, -1.5, 0.0]
[limits]
torque = false
[master]
duration = {duration}
"""
# what the gallery page links, from the cache folder: site path -> cache path
COPIED = {"summary.png": "study/summary.png",
          "tracking.png": f"study/{IRB_RUN}/tracking.png",
          "irb6620.html": "irb6620.html",
          "ur5.html": "ur5/animation.html"}


def ur5_urdf() -> Path:
    return Path(str(distribution("example-robot-data").locate_file(
        "cmeel.prefix/share/example-robot-data/robots"))) / "ur_description/urdf/ur5_robot.urdf"


def cache_key() -> str:
    """The package version and every input's content: a change to any makes new runs."""
    from cosim.results.outputs import package_version
    from cosim.scenario import SCENARIO_DIR

    h = hashlib.sha256(package_version().encode())
    h.update(Path(__file__).read_bytes())
    for name in STUDY_CASES:
        h.update((SCENARIO_DIR / f"{name}.toml").read_bytes())
    h.update(ur5_urdf().read_bytes())
    return f"{package_version()}-{h.hexdigest()[:16]}"


def cache_root() -> Path:
    default = Path.home() / ".cache" / "soacosim" / "docs-gallery"
    return Path(os.environ.get("SOACOSIM_DOCS_CACHE", default))


def verified(folder: Path) -> bool:
    """The gallery folder, its study, each study run and the UR5 run all match their
    manifests (sizes and SHA-256 of every file listed)."""
    from cosim.results.outputs import verify

    if not folder.is_dir():
        return False
    runs = [folder / "study" / c for c in STUDY_CASES]
    return all(verify(f) for f in [folder, folder / "study", *runs, folder / "ur5"])


def make_runs(folder: Path) -> None:
    """The runs, into `folder` (which must not exist)."""
    from cosim.cli import main
    from cosim.results.outputs import now, write_manifest
    from cosim.studies.study import run_study

    started = now()
    folder.mkdir(parents=True)
    run_study(folder / "study", jobs=1, cases=STUDY_CASES, duration=DURATION,
              dashboard_address=":0", echo=lambda *_: None)
    irb = folder / "study" / IRB_RUN
    if main(["animate", str(irb), "--out", str(folder / "irb6620.html")]) != 0:
        raise RuntimeError(f"gallery: soacosim animate {irb} failed (output above)")
    scenario = folder / "ur5_sines.toml"
    scenario.write_text(UR5_SCENARIO.format(urdf=ur5_urdf(), duration=DURATION))
    with contextlib.redirect_stdout(io.StringIO()):  # the run's summary JSON: not the build's
        code = main(["run", str(scenario), "--out", str(folder / "ur5"), "--quiet",
                     "--animate", "--plot"])
    if code != 0:
        raise RuntimeError(f"gallery: soacosim run {scenario} failed (output above)")
    write_manifest(folder, status="complete", started=started,
                   command="mkdocs build (docs/hooks/gallery.py)")


def gallery_folder() -> Path:
    """The cache folder of this version and these inputs, made if missing or not whole."""
    import time

    folder = cache_root() / cache_key()
    if verified(folder):
        log.info("gallery: reusing the runs in %s", folder)
        return folder
    tmp = folder.with_name(f".tmp-{folder.name}-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    t0 = time.perf_counter()
    make_runs(tmp)
    if folder.exists():  # a folder that did not verify: replaced whole
        shutil.rmtree(folder)
    tmp.rename(folder)
    log.info("gallery: runs made in %.1f s into %s", time.perf_counter() - t0, folder)
    return folder


def site_files(folder: Path) -> dict[str, Path]:
    """Site path (under gallery/) -> file: the linked figures and animations, and the
    study's report with its figures and animations (its logs left out)."""
    files = {f"gallery/{k}": folder / v for k, v in COPIED.items()}
    study = folder / "study"
    for p in sorted(study.rglob("*")):
        if p.is_file() and p.suffix in (".html", ".png", ".js", ".md"):
            files[f"gallery/study/{p.relative_to(study).as_posix()}"] = p
    return files


def on_files(files, config):
    """Add the gallery's generated files to the site (mkdocs copies them to site/gallery/)."""
    from mkdocs.structure.files import File

    folder = gallery_folder()
    for uri, path in site_files(folder).items():
        if uri.endswith(".md"):  # the study's report.md would become a page: keep it out
            continue
        files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files
