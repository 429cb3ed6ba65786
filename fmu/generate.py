"""Pack a robot FMU from a robot JSON file (run by CMake at install time).

    python fmu/generate.py --json plant/data/irb6620.json --binary soacosim_robot.so \
        --out IRB6620.fmu [--fmi 3]

Standard library only: in an isolated build the compiled `plant` extension (and maybe
numpy) is not importable, so this reads the JSON with fmu.description.spec_from_json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fmu.description import spec_from_json, write_fmu  # noqa: E402
from fmu.description3 import write_fmu3  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="robot JSON (layout of plant/data/irb6620.json)")
    ap.add_argument("--binary", required=True, help="the generic FMU shared library")
    ap.add_argument("--out", required=True, help="the .fmu to write")
    ap.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                    help="FMI version (3: --binary is the x86_64-linux FMI 3.0 library)")
    args = ap.parse_args(argv)
    if args.fmi == 3:
        write_fmu3(spec_from_json(args.json), {"x86_64-linux": args.binary}, args.out)
    else:
        write_fmu(spec_from_json(args.json), args.binary, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
