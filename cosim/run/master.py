"""A fixed-step co-simulation master for blocks with FMI-like, name-based interfaces.

Blocks are stepped in data-flow order (Gauss-Seidel: each block reads what its upstream blocks
produced at the end of the same step) or all from the previous communication point (Jacobi, as
OSP libcosim does). Time is ``t0 + k*h`` from an integer step counter. Any block can be swapped
for another with the same variable names (the hardware mirror, for instance).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

__all__ = ["Block", "Connection", "CoSimulation", "Recorder"]

Value = float | int | bool
Scheme = Literal["gauss-seidel", "jacobi"]


class Block(Protocol):
    """What the master needs of a plant block (``fmu.loading.FmuBlock`` is one).

    A block may also have ``reads_inputs(t, h) -> bool``: whether it uses its inputs in the step
    from ``t`` by ``h`` (a camera only when it takes a frame); the master then writes its inputs
    only for those steps (and always during initialization). Given an array of times ``t``, it
    answers for each (an array of bools).
    """

    instance_name: str

    def enter_initialization(self, start_time: float, stop_time: float | None) -> None: ...
    def exit_initialization(self) -> None: ...
    def set(self, values: Mapping[str, Value]) -> None: ...
    def reader(self, names: Sequence[str]) -> Callable[[], np.ndarray]: ...
    def writer(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]: ...
    def do_step(self, t: float, h: float) -> None: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class Connection:
    """``source`` output feeds ``target`` input, both written ``"instance.variable"``."""

    source: str
    target: str

    def split(self) -> tuple[str, str, str, str]:
        try:
            (src_block, src_var), (dst_block, dst_var) = (
                s.split(".", 1) for s in (self.source, self.target))
        except ValueError:
            raise ValueError(f"connection {self.source} -> {self.target}: both ends must be "
                             "written 'instance.variable'") from None
        return src_block, src_var, dst_block, dst_var


@dataclass
class _Transfer:
    """The batched connections from one block to another: one read, one write."""

    source: str
    target: str
    read: Callable[[], np.ndarray]
    write: Callable[[Sequence[Value]], None]
    source_names: list[str]
    target_names: list[str]

    def __call__(self) -> None:
        self.write(self.read())


class Recorder:
    """Samples named variables of blocks after every step into one float64 array."""

    def __init__(self, columns: Sequence[tuple[Block, Sequence[str]]], capacity: int):
        self.columns = [(b, list(names)) for b, names in columns]
        self.names = ["time"] + [f"{b.instance_name}.{n}" for b, names in columns for n in names]
        self._readers = [b.reader(list(names)) for b, names in columns]
        self._data = np.empty((max(capacity, 1), len(self.names)))
        self._count = 0

    def reserve(self, n: int) -> np.ndarray:
        """The next ``n`` rows to fill (a view); ``commit`` counts those filled."""
        while self._count + n > len(self._data):
            self._data = np.concatenate([self._data, np.empty_like(self._data)])
        return self._data[self._count:self._count + n]

    def commit(self, n: int) -> None:
        self._count += n

    def sample(self, t: float) -> None:
        row = self.reserve(1)[0]
        row[0] = t
        k = 1
        for read in self._readers:
            values = read()
            row[k:k + len(values)] = values
            k += len(values)
        self.commit(1)

    def table(self) -> dict[str, np.ndarray]:
        """The recorded columns by name (``time`` first)."""
        data = self._data[:self._count]
        return {name: data[:, k].copy() for k, name in enumerate(self.names)}


class CoSimulation:
    """Fixed-step co-simulation of ``blocks`` (given in data-flow order).

    Parameters
    ----------
    blocks : sequence of Block
        The plant blocks, upstream first (e.g. mirror, target, left, right).
    connections : sequence of Connection or (source, target) pairs
        Output-to-input couplings, ``"instance.variable"`` on both ends.
    step_size : float
        Communication step h (s).
    start_time : float
        t0 (s).
    scheme : {"gauss-seidel", "jacobi"}
        Gauss-Seidel reads each input from this step's upstream result; Jacobi reads all inputs
        from the previous communication point, like OSP libcosim.
    native : bool
        Let :meth:`advance` step the plant in one native call (``fmu.native_chain``) where it
        can: every block an FMU without a call logger, Gauss-Seidel, at most one recorder, and
        a C compiler to build the stepper. The results are the same as stepping in Python.
    """

    def __init__(self, blocks: Sequence[Block], connections: Sequence[Connection | tuple[str, str]],
                 step_size: float, *, start_time: float = 0.0, scheme: Scheme = "gauss-seidel",
                 native: bool = True):
        if not step_size > 0:
            raise ValueError(f"step_size must be > 0 s, got {step_size}")
        if scheme not in ("gauss-seidel", "jacobi"):
            raise ValueError(f"scheme must be 'gauss-seidel' or 'jacobi', got {scheme!r}")
        self.blocks = {b.instance_name: b for b in blocks}
        if len(self.blocks) != len(blocks):
            raise ValueError("block instance names must be unique")
        self.order = [b.instance_name for b in blocks]
        self.connections = [c if isinstance(c, Connection) else Connection(*c) for c in connections]
        self.step_size = step_size
        self.start_time = start_time
        self.scheme = scheme
        self.steps = 0
        self._transfers = self._batch_transfers()
        self._recorders: list[Recorder] = []
        self._native = native
        self._chain: object | None = None       # the NativeChain, made on first advance

    @property
    def time(self) -> float:
        """Current communication point t0 + k*h (s)."""
        return self.start_time + self.steps * self.step_size

    def _batch_transfers(self) -> dict[str, list[_Transfer]]:
        """Connections grouped by (source, target) block, listed under the target block."""
        pairs: dict[tuple[str, str], tuple[list[str], list[str]]] = {}
        for connection in self.connections:
            src, src_var, dst, dst_var = connection.split()
            for name in (src, dst):
                if name not in self.blocks:
                    raise ValueError(f"connection {connection.source} -> {connection.target}: "
                                     f"no block named '{name}'")
            if self.order.index(src) >= self.order.index(dst) and self.scheme == "gauss-seidel":
                raise ValueError(f"connection {connection.source} -> {connection.target} goes "
                                 "against the data-flow order of the blocks")
            outs, ins = pairs.setdefault((src, dst), ([], []))
            outs.append(src_var)
            ins.append(dst_var)
        transfers: dict[str, list[_Transfer]] = {name: [] for name in self.order}
        for (src, dst), (outs, ins) in pairs.items():
            transfers[dst].append(_Transfer(src, dst, self.blocks[src].reader(outs),
                                            self.blocks[dst].writer(ins), outs, ins))
        return transfers

    def initialize(self, stop_time: float | None = None,
                   inputs: Mapping[str, Mapping[str, Value]] | None = None) -> None:
        """Initialize every block, propagating connected values in data-flow order."""
        inputs = inputs or {}
        for name in self.order:
            self.blocks[name].enter_initialization(self.start_time, stop_time)
        for name in self.order:
            if name in inputs:
                self.blocks[name].set(inputs[name])
            for transfer in self._transfers[name]:
                transfer()
        for name in self.order:
            self.blocks[name].exit_initialization()
        self.steps = 0

    def record(self, columns: Sequence[tuple[Block, Sequence[str]]],
               capacity: int = 1024) -> Recorder:
        """Record ``columns`` after initialization (call before the first step) and each step."""
        recorder = Recorder(columns, capacity)
        recorder.sample(self.time)
        self._recorders.append(recorder)
        self._chain = None
        return recorder

    def advance(self, n: int) -> float:
        """``n`` communication steps (natively where it can, see ``native``); returns the new
        time (s)."""
        chain = self._native_chain() if n > 1 else None
        if chain is None:
            for _ in range(n):
                self.step()
            return self.time
        t0, h, first = self.start_time, self.step_size, self.steps
        times = t0 + np.arange(first, first + n) * h   # the doubles of self.time
        reads = np.ones((n, len(self.order)), np.uint8)
        for column, name in enumerate(self.order):
            rule = getattr(self.blocks[name], "reads_inputs", None)
            if rule is not None:
                reads[:, column] = rule(times, h)
        recorder = self._recorders[0] if self._recorders else None
        rows = recorder.reserve(n) if recorder else np.empty((n, 1))
        try:
            chain.advance(t0, h, first, reads, rows)
        finally:  # after a failed call, the steps done (and their rows) stay done
            self.steps += chain.completed
            if recorder:
                recorder.commit(chain.completed)
        return self.time

    def _native_chain(self):
        """The native stepper of this plant, or None where it cannot step it."""
        from fmu.loading import FmuBlock  # here: the master itself needs no FMU machinery

        blocks = [self.blocks[name] for name in self.order]
        usable = (self._native and self.scheme == "gauss-seidel" and len(self._recorders) <= 1
                  and all(type(b) is FmuBlock and b.call_logger is None for b in blocks))
        if not usable:
            return None
        if self._chain is None:
            from fmu.native_chain import NativeChain, step_chain_library

            library = step_chain_library()
            if library is None:
                self._native = False
                return None
            index = {name: k for k, name in enumerate(self.order)}
            transfers = [(index[t.source], t.source_names, index[t.target], t.target_names)
                         for name in self.order for t in self._transfers[name]]
            recorded, width = [], 1
            for block, names in (self._recorders[0].columns if self._recorders else []):
                recorded.append((index[block.instance_name], names, width))
                width += len(names)
            self._chain = NativeChain(library, blocks, transfers, recorded, width)
        return self._chain

    def step(self) -> float:
        """One communication step of all blocks; returns the new time (s)."""
        t, h = self.time, self.step_size
        reading = [name for name in self.order if self._reads_inputs(name, t, h)]
        if self.scheme == "jacobi":
            # read every output before writing any input: direct feedthrough must not leak
            pending = [(transfer, transfer.read()) for name in reading
                       for transfer in self._transfers[name]]
            for transfer, values in pending:
                transfer.write(values)
            for name in self.order:
                self.blocks[name].do_step(t, h)
        else:
            for name in self.order:
                if name in reading:
                    for transfer in self._transfers[name]:
                        transfer()
                self.blocks[name].do_step(t, h)
        self.steps += 1
        for recorder in self._recorders:
            recorder.sample(self.time)
        return self.time

    def _reads_inputs(self, name: str, t: float, h: float) -> bool:
        reads = getattr(self.blocks[name], "reads_inputs", None)
        return reads is None or reads(t, h)

    def close(self) -> None:
        for block in self.blocks.values():
            block.close()
