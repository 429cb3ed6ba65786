"""`soacosim diagram SCENARIO`: print a scenario's block diagram or its Graphviz DOT."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `soacosim diagram` to the subcommands `sub`."""
    p = sub.add_parser("diagram", help="print a scenario's block diagram",
                       description="Print the diagram of a scenario (blocks, ports, "
                                   "connections, evaluation order) or its Graphviz DOT.")
    p.add_argument("scenario", help="scenario file or shipped scenario name")
    p.add_argument("--dot", action="store_true", help="print Graphviz DOT instead")
    p.set_defaults(func=cmd_diagram)
    return p


def cmd_diagram(args: argparse.Namespace) -> int:
    """The `diagram` handler: the diagram's text (or DOT) on stdout."""
    from ..scenario import build_diagram, load

    d, ctx = build_diagram(load(args.scenario))
    print(d.to_dot() if args.dot else d)
    d.blocks["plant"].close()
    return 0
