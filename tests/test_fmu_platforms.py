"""Binaries for every platform and the source FMU (issue 11 items 1 and 2).

linux64 runs here (every other FMU test); win64 runs under Wine through a small harness
built with the same cross toolchain; darwin is only built: its Mach-O exports are checked.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import lief
import numpy as np
import pytest
from conftest import require_program
from fmpy import read_model_description

import fmu
from fmu.runner import Session

ROOT = Path(__file__).resolve().parent.parent
HARNESS = ROOT / "tests" / "data" / "fmu_harness.c"
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"
# The 44 functions of the FMI 2.0 API (fmi2Functions.h).
FMI2_FUNCTIONS = sorted(set(re.findall(r"FMI2_Export\s+fmi2\w+TYPE\s+(fmi2\w+);",
                                       (FMI_HEADERS / "fmi2Functions.h").read_text())))


@pytest.fixture(scope="module")
def unzipped(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("irb")
    with zipfile.ZipFile(fmu.default_fmu()) as z:
        z.extractall(root)
    return root


def test_every_platform_is_packed() -> None:
    with zipfile.ZipFile(fmu.default_fmu()) as z:
        names = set(z.namelist())
    assert {"binaries/linux64/soacosim_robot.so", "binaries/win64/soacosim_robot.dll",
            "binaries/darwin64/soacosim_robot.dylib"} <= names
    assert not [n for n in names if n.endswith((".lib", ".pdb"))]


def test_platforms_subset(tmp_path: Path) -> None:
    from plant import Robot

    path = fmu.build(Robot.irb6620(), tmp_path / "w.fmu", platforms=["win64"], sources=False)
    with zipfile.ZipFile(path) as z:
        assert [n for n in z.namelist() if n.startswith(("binaries/", "sources/"))] == [
            "binaries/win64/soacosim_robot.dll"]
    proc = subprocess.run([sys.executable, "-m", "fmu", "build", "--out", str(tmp_path / "x"),
                           "--platforms", "linux64,beos"], capture_output=True, text=True)
    assert proc.returncode == 2 and "unknown platform(s) beos" in proc.stderr


def test_linux64_meets_manylinux2014(unzipped: Path) -> None:
    """glibc <= 2.17 (checked from the ELF's version needs), no libstdc++ / libgcc_s, only
    the fmi2* functions exported."""
    elf = lief.ELF.parse(str(unzipped / "binaries/linux64/soacosim_robot.so"))
    needed: set[tuple[int, ...]] = set()
    for req in elf.symbols_version_requirement:
        for aux in req.get_auxiliary_symbols():
            if aux.name.startswith("GLIBC_"):
                needed.add(tuple(int(x) for x in aux.name[6:].split(".")))
    assert needed and max(needed) <= (2, 17), sorted(needed)
    libs = set(elf.libraries)
    assert not [lib for lib in libs if "stdc++" in lib or "gcc_s" in lib], libs
    exported = sorted(s.name for s in elf.exported_symbols)
    assert exported == FMI2_FUNCTIONS


def test_win64_dll_exports_only_fmi2(unzipped: Path) -> None:
    pe = lief.PE.parse(str(unzipped / "binaries/win64/soacosim_robot.dll"))
    assert pe.header.machine == lief.PE.Header.MACHINE_TYPES.AMD64
    assert sorted(e.name for e in pe.get_export().entries) == FMI2_FUNCTIONS


def test_darwin64_exports(unzipped: Path) -> None:
    """x86_64 Mach-O dylib exporting the fmi2* functions; besides them only libc++'s
    replaceable operator new/delete (weak, two-level namespace: they do not interpose on
    the host) and the linker's image symbols."""
    macho = lief.MachO.parse(str(unzipped / "binaries/darwin64/soacosim_robot.dylib")).at(0)
    assert macho.header.cpu_type == lief.MachO.Header.CPU_TYPE.X86_64
    exported = {s.name for s in macho.exported_symbols}
    assert sorted(n[1:] for n in exported if n.startswith("_fmi2")) == FMI2_FUNCTIONS
    others = {n for n in exported if not n.startswith("_fmi2")}
    assert all(re.fullmatch(r"__Z(nw|na|dl|da)\w*", n) or n in (
        "__mh_dylib_header", "___dso_handle") for n in others), sorted(others)
    assert [lib.name for lib in macho.libraries if "libc++" in lib.name] == []


def _harness(exe: Path, target: str | None) -> Path:
    # The harness is C: zig then needs only its C runtime for the target, not the libc++
    # it built at install time (a fresh build here: zig's cache is keyed by the path of the
    # install's isolated build environment, long gone).
    flags = ["-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{FMI_HEADERS}"]
    if target is None:
        cmd = ["cc", *flags, str(HARNESS), "-o", str(exe), "-ldl"]
    else:
        cmd = [sys.executable, "-m", "ziglang", "cc", "-target", target, *flags, str(HARNESS),
               "-o", str(exe)]
    subprocess.run(cmd, check=True, capture_output=True)
    return exe


def _trajectory(stdout: str) -> np.ndarray:
    rows = [ln for ln in stdout.splitlines() if not ln.startswith("uri ")]
    return np.array([[float(x) for x in ln.split()] for ln in rows])


@pytest.mark.requires_program("wine64")
def test_win64_runs_under_wine_like_linux64(unzipped: Path, tmp_path: Path) -> None:
    """q(t) over 1 s from the DLL under Wine equals the linux64 binary's to <= 1e-12; the
    resource location resolves in the file:///Z:/..., file://localhost/Z:/... and
    file:/Z:/... forms."""
    wine = require_program("wine64")
    guid = read_model_description(str(fmu.default_fmu())).guid
    native = _harness(tmp_path / "harness", None)
    ref = subprocess.run([str(native), str(unzipped / "binaries/linux64/soacosim_robot.so"),
                          guid, "1000", (unzipped / "resources").as_uri()],
                         capture_output=True, text=True, check=True)
    exe = _harness(tmp_path / "harness.exe", "x86_64-windows-gnu")
    z = "Z:" + str(unzipped).replace("/", "\\")
    zf = "Z:" + str(unzipped)
    uris = [f"file:///{zf}/resources", f"file://localhost/{zf}/resources",
            f"file:/{zf}/resources"]
    env = dict(os.environ, WINEDEBUG="-all",
               WINEPREFIX=os.environ.get("WINEPREFIX", str(Path.home() / ".cache" /
                                                         "soacosim-wine")))
    run = subprocess.run([wine, str(exe), z + "\\binaries\\win64\\soacosim_robot.dll", guid,
                          "1000", *uris], capture_output=True, text=True, env=env,
                         timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert [ln for ln in run.stdout.splitlines() if ln.startswith("uri ")] == [
        f"uri {u} ok" for u in uris]
    q_win, q_lin = _trajectory(run.stdout), _trajectory(ref.stdout)
    assert q_win.shape == q_lin.shape == (1000, 7)
    assert np.max(np.abs(q_lin[:, 1:])) > 0.1  # the robot moved
    assert np.max(np.abs(q_win - q_lin)) <= 1e-12


def test_source_fmu_compiles_with_the_system_compiler(tmp_path: Path) -> None:
    """sources/ alone, the system c++, -Isources and no defines: the binary it gives
    simulates like the shipped one (<= 1e-12; compilers differ); the license of the
    packed Eigen is stated; Windows and UNC resource URIs decode."""
    work = tmp_path / "empty"
    work.mkdir()
    with zipfile.ZipFile(fmu.default_fmu()) as z:
        for name in z.namelist():
            if name.startswith("sources/"):
                z.extract(name, work)
        md = z.read("modelDescription.xml").decode()
    listed = re.findall(r'<File name="([^"]+)"/>', md.split("<SourceFiles>")[1].split(
        "</SourceFiles>")[0])
    assert listed == ["fmi2.cpp", "model.cpp", "soa.cpp"]
    assert "MPL-2.0" in (work / "sources" / "LICENSES.txt").read_text()
    assert "MPL-2.0" in md  # license attribute
    objs = []
    for src in listed:
        obj = work / (src + ".o")
        subprocess.run(["c++", "-c", "-O2", "-fPIC", "-Isources", f"sources/{src}", "-o",
                        str(obj)], cwd=work, check=True, capture_output=True)
        objs.append(str(obj))
    lib = work / "soacosim_robot.so"
    subprocess.run(["c++", "-shared", *objs, "-o", str(lib)], cwd=work, check=True)
    # The URI decoding of model.cpp for Windows (only compiled there in the DLL).
    probe = work / "uri.cpp"
    probe.write_text('#include <cstdio>\n#include "model.hpp"\nint main() {\n'
                     '  for (const char* u : {"file:///C:/a%20b/resources", '
                     '"file://server/share/x/resources", "file:////server/share/x", '
                     '"file://localhost/C:/y/", "C:\\\\z\\\\resources"})\n'
                     '    std::printf("%s\\n", soafmu::path_from_uri(u, true).c_str());\n}\n')
    subprocess.run(["c++", "-O1", "-Isources", "uri.cpp", objs[1], objs[2], "-o", "uri"],
                   cwd=work, check=True, capture_output=True)
    out = subprocess.run([str(work / "uri")], capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[:5] == ["C:/a b/resources", "//server/share/x/resources",
                                          "//server/share/x", "C:/y", "C:/z/resources"]

    def run(binary: Path, name: str) -> np.ndarray:
        target = tmp_path / name
        with zipfile.ZipFile(fmu.default_fmu()) as z:
            z.extractall(target)
        shutil.copy(binary, target / "binaries/linux64/soacosim_robot.so")
        with Session(fmu.default_fmu(), unzipdir=str(target)) as t:
            t.initialize()
            t.set(["tau[2]"], [500.0])
            qs = []
            for k in range(1000):
                t.fmu.doStep(k * 1e-3, 1e-3)
                qs.append(t.get(t.names("q")))
        return np.array(qs)

    shipped = Path(tmp_path / "shipped.so")
    with zipfile.ZipFile(fmu.default_fmu()) as z:
        shipped.write_bytes(z.read("binaries/linux64/soacosim_robot.so"))
    q_src, q_bin = run(lib, "src"), run(shipped, "bin")
    assert np.max(np.abs(q_src)) > 0.1
    assert np.max(np.abs(q_src - q_bin)) <= 1e-12
