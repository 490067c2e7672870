"""Load and drive one FMU instance through FMPy: the choke point for every FMI call we make.

``FmuBlock`` drives an instance of an FMU loaded through ``fmpy.fmi2.FMU2Slave`` with name-based
access, batched value references, log capture and typed errors, so that the master, the tests
and the benchmarks never deal with value references or ctypes arrays. Each FMU file is read,
unpacked and its library loaded once per process (``loaded_fmu``); its instances share them.

Every FMI function that returns a status is called on the raw ctypes function of the loaded
library and its status goes through one check, ``FmuBlock._check``: fmi2Discard raises
``FmuDiscard``, fmi2Error and fmi2Fatal (and anything else above fmi2Warning) raise
``FmuCallError``, and an optional ``call_logger`` sees every call with its status. The fast
readers and writers call the raw functions themselves and enter the check only when the status
is not fmi2OK or a call logger is set, so the hot path costs one comparison per call.
"""

from __future__ import annotations

import atexit
import ctypes
import pathlib
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
    fmi2Integer,
    fmi2Real,
    fmi2ValueReference,
)

from lasersteer.errors import LasersteerError

__all__ = ["CallLogger", "FmuBlock", "FmuCallError", "FmuDiscard", "LoadedFmu", "LogMessage",
           "loaded_fmu"]

Value = float | int | bool
_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
_DISCARD = 2

#: Called after every FMI call with (function name, arguments after the component, status name).
CallLogger = Callable[[str, tuple, str], None]


def _status_name(status: int) -> str:
    return _STATUS[status] if 0 <= status < len(_STATUS) else f"status {status}"
_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


@dataclass(frozen=True)
class LoadedFmu:
    """An FMU file read, unpacked and its library loaded (shared by all its instances)."""

    model_description: object
    variables: dict[str, object]
    unzip_dir: str
    dll: object                  # the library's raw ctypes functions, argtypes set by FMPy
    library: FMU2Slave           # keeps the library loaded
    layouts: dict[tuple[str, ...], list[tuple[str, list[int], list[int]]]] = field(
        default_factory=dict, compare=False)  # names -> per type: (type, vrs, positions)

    def layout(self, names: Sequence[str]) -> list[tuple[str, list[int], list[int]]]:
        """Per variable type in ``names``: (type, value references, positions in names);
        worked out once per list of names (a plant's instances ask for the same lists)."""
        key = tuple(names)
        if key not in self.layouts:
            groups = []
            for kind in ("Real", "Integer", "Boolean"):
                positions = [k for k, n in enumerate(key) if self.variables[n].type == kind]
                if positions:
                    groups.append((kind, [self.variables[key[k]].valueReference
                                          for k in positions], positions))
            self.layouts[key] = groups
        return self.layouts[key]


_LOADED: dict[tuple[str, int, int], LoadedFmu] = {}


def loaded_fmu(fmu_path: str | Path) -> LoadedFmu:
    """The FMU at ``fmu_path``, read and loaded once per process (again if the file changes)."""
    path = Path(fmu_path).resolve()
    stat = path.stat()
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    if key not in _LOADED:
        description = read_model_description(str(path))
        unzip_dir = extract(str(path), tempfile.mkdtemp(prefix="lasersteer-fmu-"))
        atexit.register(shutil.rmtree, unzip_dir, True)
        library = FMU2Slave(guid=description.guid, unzipDirectory=unzip_dir,
                            modelIdentifier=description.coSimulation.modelIdentifier,
                            instanceName=path.stem)
        _LOADED[key] = LoadedFmu(description, {v.name: v for v in description.modelVariables},
                                 unzip_dir, library.dll, library)
    return _LOADED[key]


@dataclass(frozen=True)
class LogMessage:
    """One message an FMU sent through the logger callback."""

    instance_name: str
    status: str
    category: str
    message: str


class FmuCallError(LasersteerError, RuntimeError):
    """An FMI call returned fmi2Error or fmi2Fatal; carries the FMU's own explanation."""

    def __init__(self, instance_name: str, function: str, status: str,
                 messages: Sequence[LogMessage]):
        errors = [m.message for m in messages if m.status in ("error", "fatal")]
        reason = errors[-1] if errors else "no message logged"
        super().__init__(f"{instance_name}: {function} returned {status}: {reason}")
        self.instance_name = instance_name
        self.function = function
        self.status = status
        self.messages = list(messages)


class FmuDiscard(FmuCallError):  # noqa: N818 (named after the status: discard is no error)
    """An FMI call returned fmi2Discard: the FMU did not do what was asked (e.g. a step it could
    not complete), but the instance is not broken; a master may retry, e.g. with a shorter step
    or from a saved state."""


class FmuBlock:
    """One instance of an FMU, set up, stepped and read by name.

    Parameters
    ----------
    fmu_path : str or Path
        The ``.fmu`` file.
    instance_name : str
        Name of this instance (e.g. ``"left"``), used in messages.
    parameters : mapping, optional
        Start values by variable name, applied before initialization.
    debug_logging : bool
        Turn the FMU's debug logging on with its default categories (events, warnings and
        errors); tracing of every call is the FMU's ``logCalls`` category, enabled only by name
        (``set_debug_logging(True, ["logCalls"])``).
    call_logger : callable, optional
        Called after every FMI call with (function, arguments, status name); also settable later
        as the attribute ``call_logger``.
    """

    def __init__(self, fmu_path: str | Path, instance_name: str,
                 parameters: Mapping[str, Value] | None = None, *, debug_logging: bool = False,
                 call_logger: CallLogger | None = None):
        self.fmu_path = Path(fmu_path)
        self.instance_name = instance_name
        loaded = self._loaded = loaded_fmu(self.fmu_path)
        self.model_description = loaded.model_description
        self.variables = loaded.variables
        self.parameters = dict(parameters or {})
        self.messages: list[LogMessage] = []
        self._check_names(self.parameters)
        self._dll = loaded.dll  # raw ctypes functions (FMPy set their argtypes)
        self._callbacks = self._make_callbacks()
        resources = pathlib.Path(loaded.unzip_dir, "resources").as_uri()
        self._component = self._dll.fmi2Instantiate(
            instance_name.encode(), 1, self.model_description.guid.encode(),  # fmi2CoSimulation
            resources.encode(), ctypes.byref(self._callbacks), 0, int(debug_logging))
        if not self._component:
            raise FmuCallError(instance_name, "fmi2Instantiate", "error", self.messages)
        self.call_logger = call_logger
        self.time = 0.0

    # ---- the one place that checks FMI calls ----

    def _call(self, function: str, *args: object) -> int:
        """Call FMI ``function`` on this instance with ``args`` and check its status."""
        status = getattr(self._dll, function)(self._component, *args)
        if status or self.call_logger is not None:
            self._check(function, status, args)
        return status

    def _check(self, function: str, status: int, args: tuple = ()) -> None:
        """The status check of every FMI call: log it if asked, raise on discard or worse."""
        if self.call_logger is not None:
            self.call_logger(function, args, _status_name(status))
        if status <= 1:  # fmi2OK, fmi2Warning (the warning is in self.messages)
            return
        error = FmuDiscard if status == _DISCARD else FmuCallError
        raise error(self.instance_name, function, _status_name(status), self.messages)

    def set_debug_logging(self, on: bool, categories: Sequence[str] = ()) -> None:
        """``fmi2SetDebugLogging``: no categories means the FMU's defaults (no call tracing)."""
        names = (ctypes.c_char_p * max(len(categories), 1))(*[c.encode() for c in categories])
        self._call("fmi2SetDebugLogging", fmi2Boolean(on), len(categories), names)

    def _make_callbacks(self) -> fmi2CallbackFunctions:
        def log(_env: object, name: bytes, status: int, category: bytes, message: bytes) -> None:
            self.messages.append(LogMessage(
                (name or b"").decode(errors="replace"), _STATUS[status] if status < 6 else "?",
                (category or b"").decode(errors="replace"),
                (message or b"").decode(errors="replace")))

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(log)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(_libc.calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(_libc.free)
        return callbacks

    def _check_names(self, names: Mapping[str, Value] | Sequence[str]) -> None:
        unknown = [n for n in names if n not in self.variables]
        if unknown:
            raise KeyError(f"{self.fmu_path.name} has no variable(s) {unknown}")

    # ---- life cycle ----

    def initialize(self, start_time: float = 0.0, stop_time: float | None = None,
                   inputs: Mapping[str, Value] | None = None) -> None:
        """Set up the experiment, apply parameters and initial inputs, leave initialization."""
        self.enter_initialization(start_time, stop_time)
        if inputs:
            self.set(inputs)
        self.exit_initialization()

    def enter_initialization(self, start_time: float = 0.0, stop_time: float | None = None) -> None:
        """Set up the experiment, apply the parameters and enter initialization mode."""
        self._call("fmi2SetupExperiment", 0, 0.0, start_time, stop_time is not None,
                   0.0 if stop_time is None else stop_time)
        self.set(self.parameters)
        self._call("fmi2EnterInitializationMode")
        self.time = start_time

    def exit_initialization(self) -> None:
        self._call("fmi2ExitInitializationMode")

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point ``t`` (s) by ``h`` (s)."""
        self._call("fmi2DoStep", t, h, 1)
        self.time = t + h

    def terminate(self) -> None:
        self._call("fmi2Terminate")

    def reset(self) -> None:
        self._call("fmi2Reset")

    def close(self) -> None:
        """Free the instance (the loaded FMU stays, for the next instance)."""
        if self._component is not None:
            self._dll.fmi2FreeInstance(self._component)
            self._component = None

    def __enter__(self) -> FmuBlock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- values by name ----

    def set(self, values: Mapping[str, Value]) -> None:
        """Set variables by name, batched by type."""
        self._check_names(values)
        by_type: dict[str, tuple[list[int], list[Value]]] = {}
        for name, value in values.items():
            var = self.variables[name]
            vrs, vals = by_type.setdefault(var.type, ([], []))
            vrs.append(var.valueReference)
            vals.append(value)
        ctype = {"Real": (fmi2Real, float), "Integer": (fmi2Integer, int),
                 "Boolean": (fmi2Boolean, bool)}
        for type_name, (vrs, vals) in by_type.items():
            kind, cast = ctype[type_name]
            self._call(f"fmi2Set{type_name}", (fmi2ValueReference * len(vrs))(*vrs), len(vrs),
                       (kind * len(vals))(*[cast(v) for v in vals]))

    def get(self, names: Sequence[str]) -> np.ndarray:
        """Values of ``names`` as a float64 array (Booleans as 0/1)."""
        return self.reader(names)()

    def get_value(self, name: str) -> Value:
        """One variable's value in its own type."""
        self._check_names([name])
        value = self.get([name])[0]
        kind = self.variables[name].type
        return bool(value) if kind == "Boolean" else int(value) if kind == "Integer" else value

    def reader(self, names: Sequence[str]) -> Callable[[], np.ndarray]:
        """A fast getter of ``names`` (float64 array), with its ctypes arrays built once."""
        self._check_names(names)
        groups = [(function, vrs, len(values), np.ctypeslib.as_array(values), positions, values)
                  for (function, vrs, values, positions), _ in self._groups(names)]
        component = self._component

        def read() -> np.ndarray:
            out = np.empty(len(names))
            for function, vrs, n, view, positions, values in groups:
                status = function(component, vrs, n, values)
                if status or self.call_logger is not None:
                    self._check(function.__name__, status, (vrs, n, values))
                out[positions] = view
            return out

        return read

    def writer(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]:
        """A fast setter of ``names`` (any types), with its ctypes arrays built once."""
        self._check_names(names)
        dll = self._dll  # raw ctypes functions: they return the status, and are faster
        setters = {"Real": dll.fmi2SetReal, "Integer": dll.fmi2SetInteger,
                   "Boolean": dll.fmi2SetBoolean}
        groups = [(setters[kind], vrs, len(positions), np.ctypeslib.as_array(values),
                   np.array(positions), values)
                  for (_, vrs, values, positions), kind in self._groups(names)]
        component = self._component

        def write(values: Sequence[Value]) -> None:
            given = np.asarray(values, dtype=float)
            for function, vrs, n, view, positions, array in groups:
                view[:] = given[positions]  # numpy casts to int for Integer/Boolean arrays
                status = function(component, vrs, n, array)
                if status or self.call_logger is not None:
                    self._check(function.__name__, status, (vrs, n, array))

        return write

    def _groups(self, names: Sequence[str]) -> list[tuple[tuple, str]]:
        """Per variable type: (getter, vr array, value array, positions in names), type."""
        ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}
        dll = self._dll  # raw ctypes functions: they return the status, and are faster
        getters = {"Real": dll.fmi2GetReal, "Integer": dll.fmi2GetInteger,
                   "Boolean": dll.fmi2GetBoolean}
        return [((getters[kind], (fmi2ValueReference * len(vrs))(*vrs),
                  (ctype[kind] * len(vrs))(), positions), kind)
                for kind, vrs, positions in self._loaded.layout(names)]

    # ---- FMU state ----

    def get_state(self) -> bytes:
        """The serialized FMU state (time, variables and internal states)."""
        state = fmi2FMUstate()
        self._call("fmi2GetFMUstate", ctypes.byref(state))
        try:
            size = ctypes.c_size_t()
            self._call("fmi2SerializedFMUstateSize", state, ctypes.byref(size))
            buffer = ctypes.create_string_buffer(size.value)
            self._call("fmi2SerializeFMUstate", state, buffer, size)
            return buffer.raw
        finally:
            self._call("fmi2FreeFMUstate", ctypes.byref(state))

    def set_state(self, serialized: bytes) -> None:
        """Restore a state taken by ``get_state`` (of this model)."""
        data = bytes(serialized)
        buffer = ctypes.create_string_buffer(data, len(data))
        state = fmi2FMUstate()
        self._call("fmi2DeSerializeFMUstate", buffer, len(data), ctypes.byref(state))
        try:
            self._call("fmi2SetFMUstate", state)
        finally:
            self._call("fmi2FreeFMUstate", ctypes.byref(state))
