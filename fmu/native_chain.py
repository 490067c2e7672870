"""Several communication steps of a chain of FMU instances in one native call.

``NativeChain`` hands ``chain_advance`` of ``fmu/native/step_chain.c`` the instances' FMI
functions (taken from the libraries FMPy loaded), the batched connections, the recorded values
and which block reads its inputs in which step; it then does, per step, exactly what
``cosim.run.master.CoSimulation.step`` does in Python (Gauss-Seidel), so the results are the
same to the bit and the plant's steps cost their FMI calls. A failed call raises the error the
Python path raises (``FmuBlock``'s check). The library is built on first use like an FMU; where
there is no compiler, ``step_chain_library`` returns None and the master steps in Python.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence

import numpy as np

from fmu.loading import FmuBlock

__all__ = ["NativeChain", "step_chain_library"]

_TYPES = {"Real": 0, "Integer": 1, "Boolean": 2}
_CALLS = ("fmi2Get{}", "fmi2Set{}", "fmi2DoStep")
_TYPE_NAMES = ("Real", "Integer", "Boolean")  # by _TYPES code
_FUNCTIONS = ("fmi2DoStep", "fmi2GetReal", "fmi2SetReal", "fmi2GetInteger", "fmi2SetInteger",
              "fmi2GetBoolean", "fmi2SetBoolean")


class _Block(ctypes.Structure):
    _fields_ = [("component", ctypes.c_void_p)] + [(f, ctypes.c_void_p) for f in _FUNCTIONS]


class _Group(ctypes.Structure):
    _fields_ = [("block", ctypes.c_int), ("type", ctypes.c_int), ("count", ctypes.c_size_t),
                ("refs", ctypes.POINTER(ctypes.c_uint)),
                ("positions", ctypes.POINTER(ctypes.c_size_t))]


class _Transfer(ctypes.Structure):
    _fields_ = [("target_block", ctypes.c_int), ("width", ctypes.c_size_t),
                ("sources", ctypes.POINTER(_Group)), ("n_sources", ctypes.c_size_t),
                ("targets", ctypes.POINTER(_Group)), ("n_targets", ctypes.c_size_t)]


class _Failure(ctypes.Structure):
    _fields_ = [("step", ctypes.c_long), ("block", ctypes.c_int), ("call", ctypes.c_int),
                ("type", ctypes.c_int), ("status", ctypes.c_int)]


class _Scratch(ctypes.Structure):
    _fields_ = [("reals", ctypes.c_void_p), ("integers", ctypes.c_void_p),
                ("booleans", ctypes.c_void_p)]


_LIBRARY: list = []   # [ctypes library or None], once per process


def step_chain_library() -> ctypes.CDLL | None:
    """The native stepper, built on first use (None where it cannot be built: no compiler)."""
    if not _LIBRARY:
        from fmu.build import BuildError, build_step_chain

        try:
            library = ctypes.CDLL(str(build_step_chain()))
        except (BuildError, OSError):
            library = None
        if library is not None:
            library.chain_advance.restype = ctypes.c_long
        _LIBRARY.append(library)
    return _LIBRARY[0]


class NativeChain:
    """The plant steps of a ``CoSimulation`` in C.

    Parameters
    ----------
    library : ctypes.CDLL
        From ``step_chain_library()``.
    blocks : sequence of FmuBlock
        The blocks in data-flow order.
    transfers : sequence of (source index, source names, target index, target names)
        The batched connections, in the order the Python master makes them.
    recorded : sequence of (block index, names, first column)
        What a recorder row holds after column 0 (the time).
    row_width : int
        Columns of a recorder row.
    """

    def __init__(self, library: ctypes.CDLL, blocks: Sequence[FmuBlock],
                 transfers: Sequence[tuple[int, Sequence[str], int, Sequence[str]]],
                 recorded: Sequence[tuple[int, Sequence[str], int]], row_width: int):
        self._library, self._fmus = library, list(blocks)
        self._keep: list = []  # every ctypes array the structures point into
        self._blocks = (_Block * len(blocks))(*[self._block(b) for b in blocks])
        self._transfers = (_Transfer * max(len(transfers), 1))(
            *[self._transfer(*t) for t in transfers])
        self._n_transfers = len(transfers)
        groups = [g for index, names, first in recorded
                  for g in self._groups(index, names, first)]
        self._recorded = (_Group * max(len(groups), 1))(*groups)
        self._n_recorded = len(groups)
        self.row_width = row_width
        widest = max([len(n) for _, n, _, _ in transfers] + [len(n) for _, n, _ in recorded]
                     + [1])
        self._buffer = np.empty(widest)
        self._scratch_arrays = (np.empty(widest), np.empty(widest, np.int32),
                                np.empty(widest, np.int32))
        self._scratch = _Scratch(*[a.ctypes.data for a in self._scratch_arrays])
        self._failure = _Failure()
        self.completed = 0       # steps done by the last advance

    def _block(self, block: FmuBlock) -> _Block:
        dll = block._dll
        return _Block(block._component, *[ctypes.cast(getattr(dll, f), ctypes.c_void_p).value
                                          for f in _FUNCTIONS])

    def _groups(self, index: int, names: Sequence[str], offset: int = 0) -> list[_Group]:
        """The names of block ``index`` by type, each value at ``offset`` + its position."""
        groups = []
        for kind, vrs, positions in self._fmus[index]._loaded.layout(names):
            refs = (ctypes.c_uint * len(vrs))(*vrs)
            where = (ctypes.c_size_t * len(positions))(*[offset + k for k in positions])
            self._keep += [refs, where]
            groups.append(_Group(index, _TYPES[kind], len(positions), refs, where))
        return groups

    def _transfer(self, source: int, source_names: Sequence[str], target: int,
                  target_names: Sequence[str]) -> _Transfer:
        sources = self._groups(source, source_names)
        targets = self._groups(target, target_names)
        source_array = (_Group * len(sources))(*sources)
        target_array = (_Group * len(targets))(*targets)
        self._keep += [source_array, target_array]
        return _Transfer(target, len(source_names), source_array, len(sources),
                         target_array, len(targets))

    def advance(self, start_time: float, step_size: float, first_step: int,
                reads: np.ndarray, rows: np.ndarray) -> None:
        """Steps ``first_step`` .. ``first_step + len(reads) - 1``: ``reads`` (n, blocks) uint8,
        whether each block reads its inputs in each step; ``rows`` (n, row_width) float64
        C-contiguous, filled with the recorded values after each step."""
        n = len(reads)
        done = self._library.chain_advance(
            self._blocks, len(self._fmus), self._transfers, self._n_transfers,
            self._recorded, self._n_recorded, ctypes.c_double(start_time),
            ctypes.c_double(step_size), ctypes.c_long(first_step), ctypes.c_long(n),
            reads.ctypes.data_as(ctypes.c_void_p), rows.ctypes.data_as(ctypes.c_void_p),
            ctypes.c_size_t(self.row_width), self._buffer.ctypes.data_as(ctypes.c_void_p),
            ctypes.byref(self._scratch), ctypes.byref(self._failure))
        self.completed = done
        for block in self._fmus:
            block.time = start_time + (first_step + done) * step_size
        if done < n:
            self._raise()

    def _raise(self) -> None:
        failure = self._failure
        block = self._fmus[failure.block]
        function = _CALLS[failure.call].format(_TYPE_NAMES[failure.type])
        block._check(function, failure.status)  # raises: only statuses above warning stop
        raise RuntimeError(f"{block.instance_name}: {function} stopped the native stepper "
                           f"with status {failure.status}")

