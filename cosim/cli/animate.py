"""`soacosim animate RUN_DIR [RUN_DIR]`: the 3D animation page of one run, or two."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `soacosim animate` to the subcommands `sub`."""
    p = sub.add_parser("animate", help="3D animation of one run, or two side by side",
                       description="Write a self-contained HTML page (three.js inlined, opens "
                                   "offline) showing the robot of a run folder in 3D: links "
                                   "(its URDF meshes where it has them), joint axes, flange "
                                   "frame, desired (green) and actual (red) flange paths, "
                                   "torque bars, time and error; play/pause, time slider, "
                                   "speed. Two folders: side by side (or --overlay).")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR",
                   help="folder written by `soacosim run ... --out RUN_DIR` (one or two)")
    p.add_argument("--out", help="HTML file (default RUN_DIR/animation.html; for two runs "
                                 "A_vs_B.html beside A)")
    p.add_argument("--overlay", action="store_true",
                   help="two runs in one scene instead of side by side")
    p.add_argument("--fps", type=float, default=25.0,
                   help="frames per simulated second kept from the log (default 25; at most "
                        "2001 frames per run)")
    p.add_argument("--no-verify", action="store_true",
                   help="animate the run folder without checking its files against its "
                        "manifest.json (by default a file that differs, a missing manifest "
                        "or a run that did not finish is refused)")
    p.set_defaults(func=cmd_animate)
    return p


def cmd_animate(args: argparse.Namespace) -> int:
    """The `animate` handler: writes the page; exit 2 for a bad folder or --out."""
    if len(args.runs) > 2:
        print(f"soacosim animate: one or two RUN_DIRs, got {len(args.runs)}", file=sys.stderr)
        return 2
    if not args.fps > 0:
        print(f"soacosim animate: --fps must be > 0, got {args.fps}", file=sys.stderr)
        return 2
    runs = [Path(r) for r in args.runs]
    for r in runs:
        if not (r / "metadata.json").is_file():
            print(f"soacosim animate: {r}: not a run folder (no metadata.json; write one with "
                  "`soacosim run SCENARIO --out DIR`)", file=sys.stderr)
            return 2
    if args.out:
        out = Path(args.out)
    elif len(runs) == 1:
        out = runs[0] / "animation.html"
    else:
        a, b = (r.resolve() for r in runs)
        out = a.parent / f"{a.name}_vs_{b.name}.html"
    if out.is_dir():
        print(f"soacosim animate: --out {out}: is a directory, give a file name",
              file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    from ..results.outputs import ManifestError

    try:
        animate_quietly("soacosim animate", runs, out,
                        layout="overlay" if args.overlay else "side", fps=args.fps,
                        verify=not args.no_verify)
    except ManifestError as exc:
        how = "anyway" if exc.unfinished else "unchecked"
        print(f"soacosim animate: {exc.detail}; refused (--no-verify animates it {how})",
              file=sys.stderr)
        return 2
    print(f"animation in {out} ({out.stat().st_size / 1e6:.1f} MB; opens offline in a browser)")
    return 0


def animate_quietly(cmd: str, runs: list[Any], out: Path, **kwargs: Any) -> None:
    """write_animation, its warnings (a mesh not found, a URDF changed since the run) as
    one line each on stderr."""
    import warnings

    from ..report.animate import write_animation

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        write_animation(runs, out, **kwargs)
    for w in caught:
        print(f"{cmd}: warning: {w.message}", file=sys.stderr)
