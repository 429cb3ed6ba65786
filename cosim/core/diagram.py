"""A block diagram: blocks, named connections, checks, and the evaluation schedule.

Everything is checked before the first step, and each error names the block and port.
The schedule is built per output port (feedthrough is per port, not per block;
docs/references.md §7), so a plant whose `q` needs no input and whose `qdd` depends on
`tau` closes a loop with a controller without a false algebraic-loop error.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from .protocol import Block, dtype_of, not_a_block


class DiagramError(ValueError):
    """A wiring error, with the block and port names in the message."""


@dataclass(frozen=True)
class Connection:
    """One wire: output `src_block.src_port` drives input `dst_block.dst_port`."""

    src_block: str
    src_port: str
    dst_block: str
    dst_port: str

    def __str__(self) -> str:
        return f"{self.src_block}.{self.src_port} -> {self.dst_block}.{self.dst_port}"


@dataclass(frozen=True)
class Call:
    """One `outputs` call in the schedule: the block and the output ports it settles."""

    block: str
    ports: tuple[str, ...]


def _split(ref: str) -> tuple[str, str]:
    block, sep, port = ref.partition(".")
    if not sep or not block or not port:
        raise DiagramError(f"{ref!r}: a signal is named 'block.port'")
    return block, port


@dataclass
class Diagram:
    """Blocks connected by name: `d.connect("traj.q_d", "ctc.q_d")`."""

    blocks: dict[str, Block] = field(default_factory=dict)
    connections: list[Connection] = field(default_factory=list)

    def add(self, *blocks: Block) -> Diagram:
        for block in blocks:
            why = not_a_block(block)
            if why is not None:
                raise DiagramError(why)
            if not isinstance(block.name, str) or not block.name or any(
                    c in block.name for c in ".,\"\n"):
                raise DiagramError(f"block name {block.name!r}: use a non-empty name without "
                                   "'.', ',', quotes or newlines (signals are 'block.port')")
            if block.name in self.blocks:
                raise DiagramError(f"two blocks are named {block.name!r}")
            for kind, ports in (("input", block.input_ports), ("output", block.output_ports)):
                names = [p.name for p in ports]
                dup = sorted({n for n in names if names.count(n) > 1})
                if dup:
                    raise DiagramError(f"block {block.name!r}: two {kind} ports named {dup[0]!r}")
            self.blocks[block.name] = block
        return self

    def connect(self, src: str, *dsts: str) -> Diagram:
        """Connect output `src` ('block.port') to one or more inputs."""
        sb, sp = _split(src)
        for dst in dsts:
            db, dp = _split(dst)
            self.connections.append(Connection(sb, sp, db, dp))
        return self

    # ------------------------------------------------------------------ checks
    def _port(self, block: str, port: str, kind: str, conn: Connection) -> Any:
        if block not in self.blocks:
            raise DiagramError(f"{conn}: no block named {block!r} (blocks: "
                               f"{', '.join(self.blocks) or 'none'})")
        ports = self.blocks[block].input_ports if kind == "input" else \
            self.blocks[block].output_ports
        for p in ports:
            if p.name == port:
                return p
        names = ", ".join(p.name for p in ports) or "none"
        raise DiagramError(f"{conn}: block {block!r} has no {kind} port {port!r} "
                           f"({kind}s: {names})")

    def drivers(self) -> dict[tuple[str, str], tuple[str, str]]:
        """Map every input (block, port) to its driving output; checks everything."""
        driven: dict[tuple[str, str], tuple[str, str]] = {}
        for c in self.connections:
            sp = self._port(c.src_block, c.src_port, "output", c)
            dp = self._port(c.dst_block, c.dst_port, "input", c)
            if sp.width != dp.width:
                raise DiagramError(
                    f"{c}: width mismatch, {c.src_block}.{c.src_port} has {sp.width}, "
                    f"{c.dst_block}.{c.dst_port} has {dp.width}"
                )
            if dtype_of(sp) != dtype_of(dp):
                raise DiagramError(
                    f"{c}: type mismatch, {c.src_block}.{c.src_port} is {dtype_of(sp)}, "
                    f"{c.dst_block}.{c.dst_port} is {dtype_of(dp)} (put a "
                    f"cosim.Cast(name, {dp.width}, '{dtype_of(dp)}', source='{dtype_of(sp)}') "
                    "block between them)"
                )
            key = (c.dst_block, c.dst_port)
            if key in driven:
                other = driven[key]
                raise DiagramError(
                    f"input {c.dst_block}.{c.dst_port} has two drivers: "
                    f"{other[0]}.{other[1]} and {c.src_block}.{c.src_port}"
                )
            driven[key] = (c.src_block, c.src_port)
        for name, block in self.blocks.items():
            for p in block.input_ports:
                if (name, p.name) not in driven:
                    raise DiagramError(f"input {name}.{p.name} has no driver")
            for p in block.output_ports:
                inputs = {q.name for q in block.input_ports}
                for dep in p.depends_on:
                    if dep not in inputs:
                        raise DiagramError(
                            f"block {name!r}: output {p.name!r} depends on unknown input {dep!r}"
                        )
        return driven

    def schedule(self) -> list[Call]:
        """The order of `outputs` calls for one instant (Gauss-Seidel), from the per-port
        feedthrough graph; raises DiagramError naming the cycle of an algebraic loop."""
        driven = self.drivers()
        nodes: list[tuple[str, str]] = [
            (b, p.name) for b, blk in self.blocks.items() for p in blk.output_ports
        ]
        deps: dict[tuple[str, str], list[tuple[str, str]]] = {}
        for b, blk in self.blocks.items():
            for p in blk.output_ports:
                deps[(b, p.name)] = [driven[(b, d)] for d in p.depends_on]
        order = _toposort(nodes, deps)
        # Contract consecutive ports of one block into one call.
        calls: list[Call] = []
        for b, p in order:
            if calls and calls[-1].block == b:
                calls[-1] = Call(b, calls[-1].ports + (p,))
            else:
                calls.append(Call(b, (p,)))
        return calls

    def validate(self) -> list[Call]:
        return self.schedule()

    # ------------------------------------------------------------------ printing
    def __str__(self) -> str:
        lines = ["blocks:"]
        for name, blk in self.blocks.items():
            ins = ", ".join(f"{p.name}[{p.width}]" for p in blk.input_ports) or "-"
            outs = ", ".join(
                f"{p.name}[{p.width}]" + (f"<-({','.join(p.depends_on)})" if p.depends_on else "")
                for p in blk.output_ports
            ) or "-"
            ts = f"every {blk.sample_time:g} s" if blk.sample_time > 0 else "every step"
            lines.append(f"  {name} ({type(blk).__name__}, {ts})")
            lines.append(f"      in:  {ins}")
            lines.append(f"      out: {outs}")
        lines.append("connections:")
        lines.extend(f"  {c}" for c in self.connections)
        try:
            order = self.schedule()
            lines.append("evaluation order:")
            lines.extend(f"  {i + 1}. {c.block}: {', '.join(c.ports)}" for i, c in enumerate(order))
        except DiagramError as exc:
            lines.append(f"invalid: {exc}")
        return "\n".join(lines)

    def to_dot(self) -> str:
        """Graphviz DOT: record nodes with ports; dashed edges have no direct feedthrough."""
        out = ["digraph diagram {", "  rankdir=LR;", "  node [shape=record, fontsize=10];"]
        for name, blk in self.blocks.items():
            ins = "|".join(f"<i_{p.name}> {p.name}" for p in blk.input_ports)
            outs = "|".join(f"<o_{p.name}> {p.name}" for p in blk.output_ports)
            label = "{" + (("{" + ins + "}|") if ins else "") + f"{name}\\n{type(blk).__name__}" + (
                ("|{" + outs + "}") if outs else "") + "}"
            out.append(f'  "{name}" [label="{label}"];')
        for c in self.connections:
            dst = self.blocks.get(c.dst_block)
            feed = dst is not None and any(
                c.dst_port in p.depends_on for p in dst.output_ports
            )
            style = "" if feed else " [style=dashed]"
            src, dst_ = f'"{c.src_block}":o_{c.src_port}', f'"{c.dst_block}":i_{c.dst_port}'
            out.append(f"  {src} -> {dst_}{style};")
        out.append("}")
        return "\n".join(out)


def _toposort(
    nodes: Iterable[tuple[str, str]], deps: dict[tuple[str, str], list[tuple[str, str]]]
) -> list[tuple[str, str]]:
    """Kahn's algorithm, keeping a block's ports together where the graph allows, and
    the declaration order otherwise (a deterministic schedule)."""
    nodes = list(nodes)
    remaining = {n: set(deps[n]) for n in nodes}
    users: dict[tuple[str, str], list[tuple[str, str]]] = {n: [] for n in nodes}
    for n in nodes:
        for d in deps[n]:
            users[d].append(n)
    order: list[tuple[str, str]] = []
    ready = [n for n in nodes if not remaining[n]]
    while ready:
        last = order[-1][0] if order else None
        pick = next((n for n in ready if n[0] == last), ready[0])
        ready.remove(pick)
        order.append(pick)
        for u in users[pick]:
            remaining[u].discard(pick)
            if not remaining[u] and u not in order and u not in ready:
                ready.append(u)
        ready.sort(key=nodes.index)
    if len(order) < len(nodes):
        raise DiagramError("algebraic loop: " + _cycle(remaining) +
                           " (insert a UnitDelay block to break it)")
    return order


def _cycle(remaining: dict[tuple[str, str], set[tuple[str, str]]]) -> str:
    """One cycle among the unscheduled ports, as 'a.x -> b.y -> a.x'."""
    blocked = {n: d for n, d in remaining.items() if d}
    start = next(iter(blocked))
    path = [start]
    seen = {start: 0}
    node = start
    while True:
        node = next(d for d in blocked[node] if d in blocked)
        if node in seen:
            cyc = path[seen[node]:] + [node]
            break
        seen[node] = len(path)
        path.append(node)
    cyc.reverse()  # print in signal-flow order
    return " -> ".join(f"{b}.{p}" for b, p in cyc)
