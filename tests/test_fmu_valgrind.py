"""A plain C++ importer (tests/data/fmu_driver.cpp, dlopen only) drives the FMU through
instantiate / step / FMU state / serialize / bad input / reset / free; valgrind must
find no error and no definite leak."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from fmpy import extract, read_model_description

import fmu

DRIVER = Path(__file__).parent / "data" / "fmu_driver.cpp"
SUPPRESSIONS = Path(__file__).parent / "data" / "fmu_valgrind.supp"


def compile_driver(out: Path) -> Path:
    import fmpy

    include = Path(fmpy.__file__).parent / "c-code"
    exe = out / "fmu_driver"
    subprocess.run(["g++", "-std=c++17", "-O1", "-g", "-Wall", "-Wextra", f"-I{include}",
                    str(DRIVER), "-o", str(exe), "-ldl"], check=True)
    return exe


def driver_args(tmp: Path) -> list[str]:
    path = fmu.default_fmu()
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    # The driver's hard-coded value references come from the table.
    assert (vr["tau[1]"], vr["q[1]"], vr["qdd[1]"]) == (0, 2048, 4096)
    root = Path(extract(str(path), str(tmp / "unzipped")))
    binary = root / "binaries" / "linux64" / "soacosim_robot.so"
    return [str(binary), (root / "resources").as_uri(), md.guid]


@pytest.mark.requires_program("g++")
def test_native_driver(tmp_path: Path) -> None:
    exe = compile_driver(tmp_path)
    res = subprocess.run([str(exe), "check", *driver_args(tmp_path)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("ok")


@pytest.mark.requires_program("valgrind")
@pytest.mark.requires_program("g++")
def test_valgrind_clean(tmp_path: Path) -> None:
    exe = compile_driver(tmp_path)
    res = subprocess.run(["valgrind", "--error-exitcode=1", "--leak-check=full",
                          "--errors-for-leak-kinds=definite,indirect", "-q",
                          f"--suppressions={SUPPRESSIONS}",
                          str(exe), "check", *driver_args(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-4000:]
    assert res.stdout.startswith("ok")


@pytest.mark.requires_program("nm")
@pytest.mark.requires_program("objdump")
def test_binary_exports_only_fmi2_and_needs_only_libc() -> None:
    binary = fmu.binary_path()
    syms = subprocess.run(["nm", "-D", "--defined-only", str(binary)], capture_output=True,
                          text=True, check=True).stdout.split("\n")
    names = [line.split()[-1] for line in syms if line.strip()]
    assert names and all(n.startswith("fmi2") for n in names), names
    assert {"fmi2Instantiate", "fmi2DoStep", "fmi2GetDerivatives",
            "fmi2GetDirectionalDerivative", "fmi2DeSerializeFMUstate"} <= set(names)
    dyn = subprocess.run(["objdump", "-p", str(binary)], capture_output=True, text=True,
                         check=True).stdout
    needed = {line.split()[1] for line in dyn.splitlines() if line.strip().startswith("NEEDED")}
    assert not any("stdc++" in n or "gcc_s" in n for n in needed), needed
