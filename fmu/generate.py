"""Pack a robot FMU from a robot JSON file (run by CMake at install time).

    python fmu/generate.py --json plant/data/irb6620.json --binaries BUILD/binaries \
        --sources BUILD/sources.zip --out IRB6620.fmu
    python fmu/generate.py --fmi 3 --json plant/data/irb6620.json --binaries BUILD/binaries3 \
        --sources BUILD/sources.zip --out IRB6620_fmi3.fmu

Standard library only: in an isolated build the compiled `plant` extension (and maybe
numpy) is not importable, so this reads the JSON with fmu.description.spec_from_json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fmu.description import (  # noqa: E402
    MODEL_IDENTIFIER,
    PLATFORM_SUFFIX,
    spec_from_json,
    write_fmu,
)
from fmu.description3 import LIBRARY_SUFFIXES, write_fmu3  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="robot JSON (layout of plant/data/irb6620.json)")
    ap.add_argument("--binaries", required=True, type=Path,
                    help="folder of platform folders (fmu/crossbuild.py's binaries/, FMI 3.0: "
                         "binaries3/)")
    ap.add_argument("--sources", type=Path, help="sources.zip of fmu/crossbuild.py")
    ap.add_argument("--out", required=True, help="the .fmu to write")
    ap.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version")
    args = ap.parse_args(argv)
    suffixes = LIBRARY_SUFFIXES if args.fmi == 3 else PLATFORM_SUFFIX
    binaries = {p: args.binaries / p / (MODEL_IDENTIFIER + suffix)
                for p, suffix in suffixes.items()
                if (args.binaries / p / (MODEL_IDENTIFIER + suffix)).is_file()}
    write = write_fmu3 if args.fmi == 3 else write_fmu
    write(spec_from_json(args.json), binaries, args.out, sources=args.sources)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
