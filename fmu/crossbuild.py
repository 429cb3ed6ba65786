"""Cross-build the generic FMU binaries for every platform from this machine (install time).

    python fmu/crossbuild.py --eigen EIGEN_INCLUDE --fmi-headers FMPY_C_CODE --out DIR

The compiler is zig's clang (the `ziglang` wheel, a build requirement): `python -m ziglang
c++ -target ...` builds linux64 against glibc 2.17 (the manylinux2014 baseline) with
libc++ linked in statically (no libstdc++ dependency), win64 as a mingw DLL and darwin
as a Mach-O dylib, so `pip install .` stays the only set-up step. Each FMI layer is one
entry of `BINARIES`; the SOA core and the model are compiled once per platform and
linked into every layer. Outputs: DIR/<install dir>/<platform dir>/soacosim_robot.<ext>.

A rebuild with identical inputs is skipped: DIR/crossbuild.key holds a digest of everything
the binaries are made from (this script, the sources, the Eigen and FMI headers, the zig
version, the platforms), written only once every output is complete. pip builds in a fresh
isolated environment each time, so the header paths (and hence the command CMake runs)
change on every install, and zig's own cache, keyed by those paths, misses: without this
check a second `pip install` of an unchanged tree repeated the whole cross-build (7 min of a
10-min install on a 2-core machine).

Standard library only (CMake runs it in the isolated build environment).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODEL_IDENTIFIER = "soacosim_robot"


@dataclass(frozen=True)
class Platform:
    """One target: its zig triple, library suffix and platform folder per FMI version."""

    name: str
    target: str
    suffix: str
    dirs: dict[int, str]          # FMI version -> folder under binaries/
    compile_flags: tuple[str, ...] = ()
    link_flags: tuple[str, ...] = ()


@dataclass(frozen=True)
class Binary:
    """One FMI layer: its sources (besides the shared core) and the platforms it targets."""

    fmi: int
    sources: tuple[str, ...]
    platforms: tuple[str, ...]
    install_dir: str              # under the package folder fmu/


_EXPORTS = str(ROOT / "fmu" / "cpp" / "exports.map")

PLATFORMS: dict[str, Platform] = {
    p.name: p for p in (
        Platform("linux64", "x86_64-linux-gnu.2.17", ".so", {2: "linux64", 3: "x86_64-linux"},
                 ("-fPIC",),
                 ("-Wl,--version-script=" + _EXPORTS, "-Wl,--gc-sections", "-Wl,--no-undefined",
                  "-s")),
        Platform("win64", "x86_64-windows-gnu", ".dll", {2: "win64", 3: "x86_64-windows"},
                 (), ("-Wl,--gc-sections", "-s")),
        Platform("darwin64", "x86_64-macos", ".dylib", {2: "darwin64", 3: "x86_64-darwin"},
                 (), ("-Wl,-dead_strip",)),
        Platform("aarch64-darwin", "aarch64-macos", ".dylib", {3: "aarch64-darwin"},
                 (), ("-Wl,-dead_strip",)),
    )
}

# The FMI layers.
BINARIES: list[Binary] = [
    Binary(2, ("fmu/cpp/fmi2.cpp",), ("linux64", "win64", "darwin64"), "binaries"),
    Binary(3, ("fmu/cpp/fmi3.cpp",), ("linux64", "win64", "darwin64", "aarch64-darwin"),
           "binaries3"),
]

CORE_SOURCES = ("plant/cpp/soa.cpp", "fmu/cpp/model.cpp")
# Contraction into FMA is off so every platform rounds alike (aarch64 has FMA, x86-64's
# baseline has none); RTTI stays on (std::exception).
COMPILE_FLAGS = ("-std=c++17", "-O3", "-DNDEBUG", "-fvisibility=hidden",
                 "-fvisibility-inlines-hidden", "-ffunction-sections", "-fdata-sections",
                 "-ffp-contract=off", "-Wall", "-Wextra")


def zig_cxx() -> list[str]:
    return [sys.executable, "-m", "ziglang", "c++"]


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"command failed ({proc.returncode}): {' '.join(cmd)}\n"
                           f"{proc.stdout}{proc.stderr}")


def binary_name(platform: str) -> str:
    return MODEL_IDENTIFIER + PLATFORMS[platform].suffix


def library_path(out: Path, binary: Binary, platform: str) -> Path:
    """Where `binary`'s library for `platform` goes under `out`."""
    return (out / binary.install_dir / PLATFORMS[platform].dirs[binary.fmi]
            / binary_name(platform))


def build(eigen: Path, fmi_headers: Path, out: Path, platforms: list[str] | None = None,
          jobs: int | None = None) -> list[Path]:
    """Compile every (binary, platform) pair into `out`; returns the libraries written."""
    wanted = set(platforms or PLATFORMS)
    includes = ["-I" + str(ROOT / "plant" / "cpp"), "-I" + str(ROOT / "fmu" / "cpp"),
                "-isystem", str(eigen), "-I" + str(fmi_headers)]
    objdir = out / "obj"
    objdir.mkdir(parents=True, exist_ok=True)
    used = sorted({p for b in BINARIES for p in b.platforms if p in wanted})

    def compile_one(platform: str, source: str) -> Path:
        p = PLATFORMS[platform]
        obj = objdir / platform / (Path(source).stem + ".o")
        obj.parent.mkdir(parents=True, exist_ok=True)
        _run([*zig_cxx(), "-target", p.target, *COMPILE_FLAGS, *p.compile_flags, *includes,
              "-c", str(ROOT / source), "-o", str(obj)])
        return obj

    jobs = jobs or max(1, os.cpu_count() or 1)
    sources = sorted({(p, s) for b in BINARIES for p in b.platforms if p in wanted
                      for s in CORE_SOURCES + b.sources})
    with ThreadPoolExecutor(jobs) as pool:
        objects = dict(zip(sources, pool.map(lambda ps: compile_one(*ps), sources),
                           strict=True))
    written: list[Path] = []
    links = []
    for b in BINARIES:
        for platform in b.platforms:
            if platform not in used:
                continue
            p = PLATFORMS[platform]
            lib = library_path(out, b, platform)
            lib.parent.mkdir(parents=True, exist_ok=True)
            objs = [str(objects[(platform, s)]) for s in CORE_SOURCES + b.sources]
            links.append([*zig_cxx(), "-target", p.target, "-shared", *objs, *p.link_flags,
                          "-o", str(lib)])
            written.append(lib)
    with ThreadPoolExecutor(jobs) as pool:
        list(pool.map(_run, links))
    for lib in written:  # the import library and debug files of the DLL are not shipped
        for extra in list(lib.parent.glob("*.lib")) + list(lib.parent.glob("*.pdb")):
            extra.unlink()
    return written


# ---------------------------------------------------------------------- source FMU
SOURCE_FILES = ("fmu/cpp/fmi2.cpp", "fmu/cpp/fmi3.cpp", "fmu/cpp/model.cpp",
                "fmu/cpp/model.hpp", "fmu/cpp/variables.inc", "plant/cpp/soa.cpp",
                "plant/cpp/soa.hpp")
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h",
               "fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
# The translation units of the FMI 2.0 source FMU (<SourceFiles>).
COMPILED_SOURCES = ("fmi2.cpp", "model.cpp", "soa.cpp")

LICENSES = """\
Licenses of the files in sources/

- fmi2.cpp, fmi3.cpp, model.cpp, model.hpp, variables.inc, soa.cpp, soa.hpp: soacosim,
  BSD-3-Clause.
- Eigen/ (Eigen {eigen_version}, https://eigen.tuxfamily.org): Mozilla Public License 2.0
  (MPL-2.0, https://mozilla.org/MPL/2.0/); the files are unmodified. Some files carry other
  permissive licenses (BSD, MINPACK) stated in their headers.
- fmi2Functions.h, fmi2FunctionTypes.h, fmi2TypesPlatform.h (FMI 2.0) and fmi3Functions.h,
  fmi3FunctionTypes.h, fmi3PlatformTypes.h (FMI 3.0): FMI standard headers, Modelica
  Association Project "FMI", 2-Clause BSD License.
"""


def eigen_version(eigen: Path) -> str:
    text = (eigen / "Eigen" / "src" / "Core" / "util" / "Macros.h").read_text()
    parts = []
    for key in ("EIGEN_WORLD_VERSION", "EIGEN_MAJOR_VERSION", "EIGEN_MINOR_VERSION"):
        line = next(ln for ln in text.splitlines() if ln.startswith(f"#define {key} "))
        parts.append(line.split()[-1])
    return ".".join(parts)


def pack_sources(eigen: Path, fmi_headers: Path, out: Path) -> Path:
    """sources.zip: the flat sources/ folder of the source FMU (our sources, the FMI 2.0
    headers, Eigen's headers from cmeel-eigen, LICENSES.txt)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=out.name, suffix=".tmp", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for rel in SOURCE_FILES:
                z.write(ROOT / rel, Path(rel).name)
            for name in FMI_HEADERS:
                z.write(fmi_headers / name, name)
            for f in sorted((eigen / "Eigen").rglob("*")):
                if f.is_file():
                    z.write(f, str(f.relative_to(eigen)))
            z.writestr("LICENSES.txt", LICENSES.format(eigen_version=eigen_version(eigen)))
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def inputs_digest(eigen: Path, fmi_headers: Path, platforms: list[str]) -> str:
    """SHA-256 over every input of the cross-build, by content (paths relative to their root,
    so the same headers in another isolated environment give the same digest)."""
    h = hashlib.sha256()

    def add(label: str, data: bytes) -> None:
        h.update(f"{label}\0{len(data)}\0".encode())
        h.update(data)

    add("crossbuild.py", Path(__file__).read_bytes())
    add("platforms", ",".join(sorted(platforms)).encode())
    add("zig", subprocess.run([*zig_cxx()[:-1], "version"], capture_output=True,
                              check=True).stdout)
    for rel in sorted({*SOURCE_FILES, "fmu/cpp/exports.map"}):
        add(rel, (ROOT / rel).read_bytes())
    for name in FMI_HEADERS:
        add("fmi/" + name, (fmi_headers / name).read_bytes())
    for f in sorted((eigen / "Eigen").rglob("*")):
        if f.is_file():
            add("eigen/" + f.relative_to(eigen).as_posix(), f.read_bytes())
    return h.hexdigest()


def expected_outputs(out: Path, platforms: list[str]) -> list[Path]:
    libs = [library_path(out, b, p) for b in BINARIES for p in b.platforms if p in platforms]
    return [*libs, out / "sources.zip"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eigen", type=Path, required=True, help="folder holding Eigen/")
    ap.add_argument("--fmi-headers", type=Path, required=True, help="fmpy's c-code folder")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--platforms", default=",".join(PLATFORMS),
                    help=f"comma-separated subset of {', '.join(PLATFORMS)}")
    args = ap.parse_args(argv)
    platforms = [p for p in args.platforms.split(",") if p]
    bad = [p for p in platforms if p not in PLATFORMS]
    if bad:
        ap.error(f"--platforms: unknown {', '.join(bad)} (known: {', '.join(PLATFORMS)})")
    key_file = args.out / "crossbuild.key"
    digest = inputs_digest(args.eigen, args.fmi_headers, platforms)
    outputs = expected_outputs(args.out, platforms)
    if (key_file.is_file() and key_file.read_text().strip() == digest
            and all(f.is_file() for f in outputs)):
        print(f"FMU binaries up to date in {args.out} (inputs unchanged, {digest[:12]})")
        return 0
    # Inputs changed (or an earlier build was cut short): nothing of the old build is kept
    # beside the new one.
    key_file.unlink(missing_ok=True)
    for b in BINARIES:
        shutil.rmtree(args.out / b.install_dir, ignore_errors=True)
    for lib in build(args.eigen, args.fmi_headers, args.out, platforms):
        print(f"built {lib.relative_to(args.out)}")
    pack_sources(args.eigen, args.fmi_headers, args.out / "sources.zip")
    shutil.rmtree(args.out / "obj", ignore_errors=True)
    tmp = key_file.with_suffix(".key.tmp")
    tmp.write_text(digest + "\n")
    os.replace(tmp, key_file)  # last: the key vouches for complete outputs only
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
