"""Pack a robot FMU from a robot JSON file (run by CMake at install time).

    python fmu/generate.py --json plant/data/irb6620.json --binaries BUILD/binaries \
        --sources BUILD/sources.zip --out IRB6620.fmu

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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="robot JSON (layout of plant/data/irb6620.json)")
    ap.add_argument("--binaries", required=True, type=Path,
                    help="folder of FMI 2.0 platform folders (fmu/crossbuild.py's binaries/)")
    ap.add_argument("--sources", type=Path, help="sources.zip of fmu/crossbuild.py")
    ap.add_argument("--out", required=True, help="the .fmu to write")
    args = ap.parse_args(argv)
    binaries = {p: args.binaries / p / (MODEL_IDENTIFIER + suffix)
                for p, suffix in PLATFORM_SUFFIX.items()
                if (args.binaries / p / (MODEL_IDENTIFIER + suffix)).is_file()}
    write_fmu(spec_from_json(args.json), binaries, args.out, sources=args.sources)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
