"""A bounded FMI 2.0 fuzzer for the plant and controller FMUs, on their raw binaries through
ctypes.

Each trial is one seeded, random sequence of FMI calls on one model: call sequences in any order,
extreme values (NaN, inf, huge, tiny, negative, denormal, out of range) for parameters and inputs,
random step sizes, damaged serialized states (bit flips, fields overwritten with extreme values),
and FMUstate pointers of another model or of garbage. Each trial runs in a forked child with a
timeout, so that a crash or a hang is counted rather than fatal. A trial also fails when

- a call returning fmi2OK leaves a Real variable NaN or inf (read after every fmi2OK call), or
- a call returning fmi2Error logs no error message.

Only the standard library is imported, so the same driver runs under an LD_PRELOADed sanitizer
runtime. Run ``python fmi_fuzz_driver.py FMU_DIR --trials N --seed S``; it prints one JSON summary.
The state layout below (``state_fields``) mirrors ``models/*/config.h`` and ``fmu_instance.h``;
``check_layout`` compares its size with the FMU's own serialized size.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import random
import re
import select
import signal
import struct
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

MODELS = ("MirrorS334", "DeformableTarget", "PinholeCamera", "LearnedJacobian")
OK, WARNING, DISCARD, ERROR, FATAL = range(5)
HEADER_SIZE = 48  # StateHeader: magic, size, token[40]
INT_MIN, INT_MAX = -(2**31), 2**31 - 1
# ModelState flags (fmu_instance.h) of the phases in which fmi2GetReal is allowed:
# initialization, step complete, step failed, terminated, error
GET_PHASES = (1 << 2) | (1 << 3) | (1 << 4) | (1 << 5) | (1 << 6)
STEP_COMPLETE_PHASE, ERROR_PHASE = 1 << 3, 1 << 6

# ---------------------------------------------------------------------------- loading


@dataclass
class Var:
    name: str
    vr: int
    type: str  # Real, Integer, Boolean
    causality: str
    variability: str
    min: float | None
    max: float | None


@dataclass
class Model:
    name: str
    guid: str
    variables: list[Var]
    library: Path
    marker_count: int


def load_model(fmu: Path, into: Path) -> Model:
    """Unzip ``fmu`` into ``into`` and read its variables from modelDescription.xml."""
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(into)
    root = ET.parse(into / "modelDescription.xml").getroot()
    variables = []
    for sv in root.iter("ScalarVariable"):
        kind = next(child for child in sv if child.tag in ("Real", "Integer", "Boolean"))
        bound = {b: float(kind.get(b)) if kind.get(b) is not None else None for b in ("min", "max")}
        variables.append(Var(sv.get("name"), int(sv.get("valueReference")), kind.tag,
                             sv.get("causality"), sv.get("variability"), bound["min"],
                             bound["max"]))
    name = root.find("CoSimulation").get("modelIdentifier")
    markers = sum(1 for v in variables if v.name.startswith("marker_") and v.name.endswith("_x")
                  or v.name.startswith("left_marker_") and v.name.endswith("_u"))
    return Model(name, root.get("guid"), variables, into / "binaries" / "linux64" / f"{name}.so",
                 markers)


# ------------------------------------------------------------------ the state's layout

_SIZES = {"d": 8, "i": 4, "q": 8, "Q": 8}


def _internal_fields(model: Model) -> list[tuple[str, str, int]]:
    """(name, struct code, count) of ModelInternal, as in the model's config.h."""
    n = model.marker_count
    if model.name == "MirrorS334":
        fields = [("tilt", "d", 2), ("tilt_rate", "d", 2), ("setpoint", "d", 2),
                  ("cached_dt", "d", 1), ("transition", "d", 8)]
        for k in range(512):  # DELAY_CAPACITY
            fields += [(f"commands[{k}].time", "d", 1), (f"commands[{k}].target", "d", 2),
                       (f"commands[{k}].velocity", "d", 2)]
        return fields + [("head", "i", 1), ("filled", "i", 1), ("wrapped", "i", 1)]
    if model.name == "DeformableTarget":
        return [("unused", "d", 1)]
    if model.name == "LearnedJacobian":
        return _controller_fields(n)
    fields = []
    for k in range(17):  # FRAME_RING
        fields += [(f"frames[{k}].time", "d", 1), (f"frames[{k}].spot_u", "d", 1),
                   (f"frames[{k}].spot_v", "d", 1), (f"frames[{k}].spot_in_front", "i", 1),
                   (f"frames[{k}].spot_visible", "i", 1),
                   (f"frames[{k}].markers_in_view", "i", 1),
                   (f"frames[{k}].marker_u", "d", n), (f"frames[{k}].marker_v", "d", n)]
    return fields + [("frames_taken", "q", 1), ("rng", "Q", 4)]


def _estimator_fields(prefix: str) -> list[tuple[str, str, int]]:
    return [(f"{prefix}.seed_weight", "d", 1), (f"{prefix}.trend_weight", "d", 1),
            (f"{prefix}.head", "i", 1), (f"{prefix}.count", "i", 1), (f"{prefix}.window", "i", 1),
            (f"{prefix}.trend", "i", 1)]


def _window_fields(prefix: str, count: int) -> list[tuple[str, str, int]]:
    fields = []
    for k in range(count):
        fields += [(f"{prefix}[{k}].u", "d", 2), (f"{prefix}[{k}].dp", "d", 2),
                   (f"{prefix}[{k}].valid", "i", 1), (f"{prefix}[{k}].unused", "i", 1)]
    return fields


def _controller_fields(n: int) -> list[tuple[str, str, int]]:
    """LearnedJacobian's ModelInternal (models/LearnedJacobian/config.h)."""
    fields = []
    for side in range(2):
        p = f"image[{side}]"
        fields += _estimator_fields(f"{p}.estimator") + _estimator_fields(f"{p}.probe")
        fields += _window_fields(f"{p}.ring", 2000) + _window_fields(f"{p}.probe_ring", 8)
        fields += [(f"{p}.{name}", "d", count) for name, count in (
            ("lag_product", 1), ("square", 1), ("previous_residual", 2), ("position", 2),
            ("variance", 1), ("detection", 2), ("sigma", 1), ("jacobian", 4), ("drift", 2),
            ("gain", 1), ("lateral_gain", 1), ("markers", 2 * n))]
        fields += [(f"{p}.{name}", "i", 1) for name in (
            "noise_count", "has_previous_residual", "has_position", "has_detection", "noisy",
            "measured", "has_curve", "unused")]
    for k in range(60):  # CALIBRATION_WINDOW
        p = f"calibration.frames[{k}]"
        fields += [(f"{p}.tilts", "d", 2), (f"{p}.beam", "d", 3), (f"{p}.points", "d", 4),
                   (f"{p}.depth", "d", 1), (f"{p}.seen", "i", 2)]
    fields += [("calibration.params", "d", 12), ("calibration.head", "i", 1),
               ("calibration.count", "i", 1), ("calibration.started", "i", 1),
               ("calibration.unused", "i", 1)]
    fields += [("tilt_step", "d", 2), ("diag", "d", 15), ("angles", "d", 2), ("command", "d", 4),
               ("last_step_start", "d", 1), ("frames_passed", "q", 1), ("counts", "i", 8)]
    return fields + [(name, "i", 1) for name in ("has_angles", "started", "finished", "unused")]


_LAYOUTS: dict[tuple[str, int], tuple[dict[str, tuple[int, str]], int]] = {}


def state_fields(model: Model) -> tuple[dict[str, tuple[int, str]], int]:
    """Offset in the serialized state and struct code of every scalar field; and the size
    (computed once per model: the controller's state has some 170000 fields)."""
    key = (model.name, model.marker_count)
    if key not in _LAYOUTS:
        _LAYOUTS[key] = _state_fields(model)
    return _LAYOUTS[key]


def _state_fields(model: Model) -> tuple[dict[str, tuple[int, str]], int]:
    """Offset in the serialized state and struct code of every scalar field; and the size.

    ModelData is {time, start_time, stop_time, stop_time_defined, state, outputs_dirty,
    Variables v, ModelInternal s}; Variables holds the variables in modelDescription order
    (an array's elements are consecutive), each with its natural C alignment.
    """
    fields: dict[str, tuple[int, str]] = {}
    offset = HEADER_SIZE

    def put(name: str, code: str, count: int = 1) -> None:
        nonlocal offset
        size = _SIZES[code]
        offset = (offset + size - 1) // size * size
        for k in range(count):
            fields[name if count == 1 else f"{name}[{k}]"] = (offset, code)
            offset += size

    for name in ("time", "start_time", "stop_time"):
        put(name, "d")
    for name in ("stop_time_defined", "state", "outputs_dirty"):
        put(name, "i")
    for var in model.variables:
        put(f"v.{var.name}", "d" if var.type == "Real" else "i")
    offset = (offset + 7) // 8 * 8  # Variables and ModelInternal hold doubles: 8-aligned
    for name, code, count in _internal_fields(model):
        put(f"s.{name}", code, count)
    offset = (offset + 7) // 8 * 8
    return fields, offset


def overwrite(state: bytes, fields: dict[str, tuple[int, str]], name: str, value: float) -> bytes:
    """``state`` with field ``name`` set to ``value`` (cast to the field's type)."""
    offset, code = fields[name]
    if code == "d":
        packed = struct.pack("<d", value)
    else:
        bits = 8 * _SIZES[code]
        packed = struct.pack("<" + code, int(value) % 2**bits if code in "Q" else
                             max(-(2 ** (bits - 1)), min(2 ** (bits - 1) - 1, int(value))))
    return state[:offset] + packed + state[offset + len(packed):]


# ------------------------------------------------------------------------ FMI binding

LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_char_p)
ALLOCATE = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t)
FREE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
STEP_FINISHED = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int)


class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ALLOCATE), ("freeMemory", FREE),
                ("stepFinished", STEP_FINISHED), ("componentEnvironment", ctypes.c_void_p)]


_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]

P, SZ, DBL, INT = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_double, ctypes.c_int
_SIGNATURES = {
    "fmi2Instantiate": ([ctypes.c_char_p, INT, ctypes.c_char_p, ctypes.c_char_p,
                         ctypes.POINTER(Callbacks), INT, INT], P),
    "fmi2FreeInstance": ([P], None),
    "fmi2SetDebugLogging": ([P, INT, SZ, ctypes.POINTER(ctypes.c_char_p)], INT),
    "fmi2SetupExperiment": ([P, INT, DBL, DBL, INT, DBL], INT),
    "fmi2EnterInitializationMode": ([P], INT),
    "fmi2ExitInitializationMode": ([P], INT),
    "fmi2Terminate": ([P], INT),
    "fmi2Reset": ([P], INT),
    "fmi2GetReal": ([P, P, SZ, P], INT),
    "fmi2GetInteger": ([P, P, SZ, P], INT),
    "fmi2GetBoolean": ([P, P, SZ, P], INT),
    "fmi2SetReal": ([P, P, SZ, P], INT),
    "fmi2SetInteger": ([P, P, SZ, P], INT),
    "fmi2SetBoolean": ([P, P, SZ, P], INT),
    "fmi2GetString": ([P, P, SZ, P], INT),
    "fmi2GetFMUstate": ([P, ctypes.POINTER(P)], INT),
    "fmi2SetFMUstate": ([P, P], INT),
    "fmi2FreeFMUstate": ([P, ctypes.POINTER(P)], INT),
    "fmi2SerializedFMUstateSize": ([P, P, ctypes.POINTER(SZ)], INT),
    "fmi2SerializeFMUstate": ([P, P, P, SZ], INT),
    "fmi2DeSerializeFMUstate": ([P, P, SZ, ctypes.POINTER(P)], INT),
    "fmi2DoStep": ([P, DBL, DBL, INT], INT),
    "fmi2CancelStep": ([P], INT),
    "fmi2GetStatus": ([P, INT, ctypes.POINTER(INT)], INT),
    "fmi2GetRealStatus": ([P, INT, ctypes.POINTER(DBL)], INT),
    "fmi2GetBooleanStatus": ([P, INT, ctypes.POINTER(INT)], INT),
}


def bind(library: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(library))
    for name, (argtypes, restype) in _SIGNATURES.items():
        function = getattr(lib, name)
        function.argtypes, function.restype = argtypes, restype
    return lib


class Instance:
    """One FMU instance with the messages its logger received."""

    def __init__(self, lib: ctypes.CDLL, model: Model, name: bytes = b"fuzz"):
        self.lib, self.model, self.messages = lib, model, []

        def log(_env, _name, status, _category, message):
            self.messages.append((status, (message or b"").decode(errors="replace")))

        self.callbacks = Callbacks(LOGGER(log), ALLOCATE(_libc.calloc), FREE(_libc.free),
                                   STEP_FINISHED(), None)
        self.c = lib.fmi2Instantiate(name, 1, model.guid.encode(), b"file:///tmp",
                                     ctypes.byref(self.callbacks), 0, 0)
        if not self.c:
            raise RuntimeError(f"{model.name}: fmi2Instantiate failed")

    def call(self, function: str, *args) -> int:
        return getattr(self.lib, function)(self.c, *args)

    def free(self) -> None:
        self.lib.fmi2FreeInstance(self.c)


# ---------------------------------------------------------------------- value pools

REAL_EXTREMES = (math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, 5e-324, -5e-324,
                 2.2250738585072014e-308, 1e-300, 1e-200, 1e-15, 1e-8, 1e-3, 1.0, -1.0, 1e7,
                 5e7, 1e200, -1e200, 1e300, -1e300, 1.7976931348623157e308,
                 -1.7976931348623157e308)
INT_EXTREMES = (0, 1, -1, 2, 3, 16, 17, 64, 65, 511, 512, 513, 999, 1000, 10**7, -(10**7),
                5 * 10**7, INT_MIN, INT_MIN + 1, INT_MAX, INT_MAX - 1)
BOOL_VALUES = (0, 1, 1, 0, 2, -1, 255)
STEP_SIZES = (1e-3, 1e-3, 1e-4, 1e-4, 4e-2, 1e-5, 1e-2, 0.1, 1.0, 1e-300, 5e-324, 1e-15,
              1e-13, 0.0, -1e-3, math.nan, math.inf, 1e300, 1e6, 1e4, 10.0)
START_TIMES = (0.0, 0.0, 0.0, 1e-3, -1.0, 1e300, -1e300, 1e9, 1e15, 5e-324, math.nan,
               math.inf)


def in_range(rng: random.Random, var: Var) -> float:
    lo = var.min if var.min is not None else -10.0
    hi = var.max if var.max is not None else 10.0
    lo, hi = max(lo, -1e3), min(hi, 1e3)
    value = rng.choice((lo, hi, rng.uniform(lo, hi), rng.uniform(lo, hi)))
    return round(value) if var.type == "Integer" else value


def real_value(rng: random.Random, var: Var) -> float:
    r = rng.random()
    if r < 0.6:
        return in_range(rng, var)
    if r < 0.67 and var.min is not None:
        return rng.choice((var.min, math.nextafter(var.min, -math.inf), -var.min))
    if r < 0.72 and var.max is not None:
        return rng.choice((var.max, math.nextafter(var.max, math.inf), var.max * 10))
    return rng.choice(REAL_EXTREMES)


def int_value(rng: random.Random, var: Var) -> int:
    if rng.random() < 0.5:
        return int(in_range(rng, var))
    return rng.choice(INT_EXTREMES)


# -------------------------------------------------------------------------- one trial


_GROUPS: dict[str, list[list[str]]] = {}


def field_groups(model_name: str, fields: dict[str, tuple[int, str]]) -> list[list[str]]:
    """The state's fields grouped by name without indices (s.commands[3].time ->
    s.commands[].time); computed once per model (before the trials fork)."""
    if model_name not in _GROUPS:
        groups: dict[str, list[str]] = {}
        for name in fields:
            groups.setdefault(re.sub(r"\[\d+\]", "[]", name), []).append(name)
        _GROUPS[model_name] = list(groups.values())
    return _GROUPS[model_name]


class TrialError(Exception):
    """A trial broke a promise (NaN after fmi2OK, an error without a message)."""


class Trial:
    def __init__(self, lib, model: Model, others: dict[str, tuple], rng: random.Random,
                 fields: dict[str, tuple[int, str]]):
        self.lib, self.model, self.rng, self.fields = lib, model, rng, fields
        self.inst = Instance(lib, model)
        self.others = others
        self.groups = field_groups(model.name, fields)
        self.stats: dict[str, list[int]] = {}
        self.states: list[ctypes.c_void_p] = []
        self.good: list[ctypes.c_void_p] = []  # those taken after a step completed
        self.saved: list[bytes] = []
        self.time = 0.0
        self.log: list[str] = []
        self.reals = [v for v in model.variables if v.type == "Real"]
        self.real_vrs = (ctypes.c_uint * len(self.reals))(*[v.vr for v in self.reals])
        self.real_values = (ctypes.c_double * len(self.reals))()
        self.settable = [v for v in model.variables if v.causality in ("parameter", "input")]
        self.scratch = ctypes.c_void_p()  # for phase(); not one of self.states
        self.scratch_bytes = ctypes.create_string_buffer(state_fields(model)[1])

    # -- checks after each call

    def checked(self, function: str, *args) -> int:
        before = len(self.inst.messages)
        status = self.inst.call(function, *args)
        self.log.append(f"{function} -> {status}")
        counts = self.stats.setdefault(function, [0] * 5)
        counts[min(status, 4)] += 1
        if status == ERROR and not any(s >= ERROR for s, _ in self.inst.messages[before:]):
            raise TrialError(f"{function} returned fmi2Error without logging an error")
        if status == OK:
            self.outputs_finite(function)
        return status

    def phase(self) -> int:
        """The instance's FMI phase (the ModelState flag), read from a scratch FMU state."""
        if self.inst.call("fmi2GetFMUstate", ctypes.byref(self.scratch)) != OK:
            return 0
        if self.inst.call("fmi2SerializeFMUstate", self.scratch, self.scratch_bytes,
                          len(self.scratch_bytes)) != OK:
            return 0
        offset, _ = self.fields["state"]
        return struct.unpack_from("<i", self.scratch_bytes, offset)[0]

    def outputs_finite(self, after: str) -> None:
        if not self.phase() & GET_PHASES:
            return
        status = self.inst.call("fmi2GetReal", self.real_vrs, len(self.reals), self.real_values)
        if status != OK:
            return
        bad = [(v.name, self.real_values[k]) for k, v in enumerate(self.reals)
               if not math.isfinite(self.real_values[k])]
        if bad:
            raise TrialError(f"after {after} returned fmi2OK, Real variables are not finite: "
                          f"{bad[:4]}")

    # -- operations

    def op_set(self) -> None:
        rng = self.rng
        pool = self.model.variables if rng.random() < 0.15 else self.settable
        chosen = rng.sample(pool, min(len(pool), rng.choice((1, 1, 1, 2, 4))))
        for kind, function, ctype in (("Real", "fmi2SetReal", ctypes.c_double),
                                      ("Integer", "fmi2SetInteger", ctypes.c_int),
                                      ("Boolean", "fmi2SetBoolean", ctypes.c_int)):
            group = [v for v in chosen if v.type == kind]
            if not group:
                continue
            if kind == "Real":
                values = [real_value(rng, v) for v in group]
            elif kind == "Integer":
                values = [int_value(rng, v) for v in group]
            else:
                values = [rng.choice(BOOL_VALUES) for _ in group]
            vrs = [v.vr for v in group]
            if rng.random() < 0.03:
                vrs[0] = rng.choice((99999, 2**31, 2**32 - 1))
            self.checked(function, (ctypes.c_uint * len(vrs))(*vrs), len(vrs),
                         (ctype * len(values))(*values))

    def op_setup(self) -> None:
        rng = self.rng
        start = rng.choice(START_TIMES)
        stop_defined = rng.random() < 0.4
        stop = rng.choice((start + 10.0, start, start - 1.0, math.inf, math.nan, 1e-3, 1.0))
        if self.checked("fmi2SetupExperiment", 0, 0.0, start, int(stop_defined), stop) == OK:
            self.time = start

    def op_step(self) -> None:
        rng = self.rng
        t = ctypes.c_double()
        if self.inst.call("fmi2GetRealStatus", 2, ctypes.byref(t)) == OK:  # LastSuccessfulTime
            self.time = t.value
        h = rng.choice(STEP_SIZES) if rng.random() < 0.7 else 10 ** rng.uniform(-16, 3)
        start = self.time if rng.random() < 0.9 else rng.choice((self.time + h, -1.0, math.nan))
        self.checked("fmi2DoStep", start, h, rng.choice((0, 1)))

    def op_get(self) -> None:
        n = len(self.model.variables)
        vrs = (ctypes.c_uint * n)(*[v.vr for v in self.model.variables])
        kind = self.rng.choice(("fmi2GetInteger", "fmi2GetBoolean", "fmi2GetReal"))
        values = (ctypes.c_double * n)() if kind == "fmi2GetReal" else (ctypes.c_int * n)()
        wanted = [v for v in self.model.variables if v.type == kind[7:]]
        wanted_vrs = (ctypes.c_uint * max(1, len(wanted)))(*[v.vr for v in wanted])
        if self.rng.random() < 0.2:
            self.checked(kind, vrs, n, values)  # mixed types: refused
        else:
            self.checked(kind, wanted_vrs, len(wanted), values)

    def op_phase(self) -> None:
        function = self.rng.choice(("fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
                                    "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset",
                                    "fmi2CancelStep"))
        self.checked(function)

    def op_logging(self) -> None:
        names = self.rng.choice(((), (b"logCalls",), (b"logEvents", b"logStatusError"),
                                 (b"logNothing",), (None,)))
        array = (ctypes.c_char_p * max(1, len(names)))(*names)
        self.checked("fmi2SetDebugLogging", self.rng.choice((0, 1)), len(names), array)

    def op_status(self) -> None:
        value, real = ctypes.c_int(), ctypes.c_double()
        kind = self.rng.randrange(5)
        if self.rng.random() < 0.5:
            self.checked("fmi2GetStatus", kind, ctypes.byref(value))
        elif self.rng.random() < 0.5:
            self.checked("fmi2GetRealStatus", kind, ctypes.byref(real))
        else:
            self.checked("fmi2GetBooleanStatus", kind, ctypes.byref(value))

    def op_get_state(self) -> None:
        if self.states and self.rng.random() < 0.3:
            state = self.rng.choice(self.states)  # overwrite one we hold
        else:
            state = ctypes.c_void_p()
        good = self.phase() == STEP_COMPLETE_PHASE
        if self.checked("fmi2GetFMUstate", ctypes.byref(state)) == OK and state not in self.states:
            self.states.append(state)
            if good:
                self.good.append(state)
        if state.value and self.rng.random() < 0.5:
            self.saved.append(self.serialize(state))

    def serialize(self, state: ctypes.c_void_p) -> bytes:
        size = ctypes.c_size_t()
        if self.inst.call("fmi2SerializedFMUstateSize", state, ctypes.byref(size)) != OK:
            return b""
        buffer = ctypes.create_string_buffer(size.value)
        if self.checked("fmi2SerializeFMUstate", state, buffer, size.value) != OK:
            return b""
        return buffer.raw

    def op_set_state(self) -> None:
        if self.states:
            self.checked("fmi2SetFMUstate", self.rng.choice(self.states))

    def op_free_state(self) -> None:
        if self.states:
            state = self.states.pop(self.rng.randrange(len(self.states)))
            if state in self.good:
                self.good.remove(state)
            self.checked("fmi2FreeFMUstate", ctypes.byref(state))

    def damage(self, state: bytes) -> bytes:
        rng = self.rng
        data = bytearray(state)
        for _ in range(rng.choice((1, 1, 2, 3))):
            r = rng.random()
            if r < 0.3:  # bit flips
                for _ in range(rng.choice((1, 2, 8))):
                    bit = rng.randrange(HEADER_SIZE * 8 if rng.random() < 0.05 else len(data) * 8)
                    data[bit // 8] ^= 1 << (bit % 8)
            elif r < 0.9:  # a field of the layout (any group alike) set to an extreme value
                name = rng.choice(rng.choice(self.groups))
                code = self.fields[name][1]
                value = rng.choice(REAL_EXTREMES) if code == "d" else rng.choice(INT_EXTREMES)
                data = bytearray(overwrite(bytes(data), self.fields, name, value))
            else:  # random bytes over a random stretch
                start = rng.randrange(len(data))
                length = min(len(data) - start, rng.choice((4, 8, 64)))
                data[start:start + length] = rng.randbytes(length)
        if rng.random() < 0.05:
            data = data[:rng.randrange(len(data))] if rng.random() < 0.5 else data + b"\0" * 8
        return bytes(data)

    def op_deserialize(self) -> None:
        if not self.saved:
            return
        data = self.rng.choice(self.saved)
        if self.rng.random() < 0.85:
            data = self.damage(data)
        buffer = ctypes.create_string_buffer(data, max(1, len(data)))
        state = ctypes.c_void_p()
        if self.rng.random() < 0.2 and self.states:
            state = self.rng.choice(self.states)  # deserialize into one we hold
        status = self.checked("fmi2DeSerializeFMUstate", buffer, len(data), ctypes.byref(state))
        if status == OK:
            if state not in self.states:
                self.states.append(state)
            if self.rng.random() < 0.8:
                self.checked("fmi2SetFMUstate", state)

    def op_foreign_state(self) -> None:
        """A state pointer of another model, or a pointer to garbage, to the state calls."""
        rng = self.rng
        if rng.random() < 0.5 and self.others:
            other, other_state = self.others[rng.choice(list(self.others))]
            pointer = ctypes.c_void_p(other_state.value)
        else:
            garbage = ctypes.create_string_buffer(rng.randbytes(rng.choice((8, 48, 4096))))
            self._garbage = garbage  # keep alive for the call
            pointer = ctypes.c_void_p(ctypes.addressof(garbage))
        function = rng.choice(("fmi2SetFMUstate", "fmi2FreeFMUstate", "fmi2GetFMUstate",
                               "fmi2SerializedFMUstateSize", "fmi2DeSerializeFMUstate"))
        if function == "fmi2SetFMUstate":
            status = self.checked(function, pointer)
        elif function == "fmi2SerializedFMUstateSize":
            size = ctypes.c_size_t()
            status = self.checked(function, pointer, ctypes.byref(size))
        elif function == "fmi2DeSerializeFMUstate":
            data = self.saved[0] if self.saved else b"\0" * 64
            buffer = ctypes.create_string_buffer(data, len(data))
            status = self.checked(function, buffer, len(data), ctypes.byref(pointer))
        else:
            status = self.checked(function, ctypes.byref(pointer))
        if status == OK:
            raise TrialError(f"{function} accepted a foreign FMUstate")

    def recover(self) -> None:
        """Out of the error state as a master would: restore a good state, or reset."""
        if self.good and self.rng.random() < 0.6:
            self.checked("fmi2SetFMUstate", self.rng.choice(self.good))
        else:
            self.checked("fmi2Reset")
            self.valid_start(always=True)

    def valid_start(self, always: bool = False) -> None:
        """Often start well: set up and initialize, so that deep states are reached."""
        if always or self.rng.random() < 0.75:
            self.checked("fmi2SetupExperiment", 0, 0.0, 0.0, 0, 0.0)
            self.checked("fmi2EnterInitializationMode")
            for _ in range(self.rng.randrange(3)):
                self.op_set()
            self.checked("fmi2ExitInitializationMode")
            self.time = 0.0

    OPS = (("op_set", 8), ("op_step", 8), ("op_get", 3), ("op_phase", 2), ("op_setup", 1),
           ("op_logging", 1), ("op_status", 1), ("op_get_state", 3), ("op_set_state", 2),
           ("op_free_state", 1), ("op_deserialize", 4), ("op_foreign_state", 1))

    def run(self, calls: int) -> None:
        names = [name for name, _ in self.OPS]
        weights = [w for _, w in self.OPS]
        self.valid_start()
        for _ in range(calls):
            if self.phase() == ERROR_PHASE and self.rng.random() < 0.7:
                self.recover()
            getattr(self, self.rng.choices(names, weights)[0])()
        for state in self.states[: len(self.states) // 2]:  # the rest die with the instance
            self.checked("fmi2FreeFMUstate", ctypes.byref(state))
        self.inst.free()


def run_trial(fmus: dict[str, tuple], seed: int, model_name: str, calls: int,
              stats: dict[str, list[int]]) -> None:
    """One trial; the statuses returned, per function, are added to ``stats``."""
    rng = random.Random(seed)
    lib, model, fields = fmus[model_name]
    others = {}
    for name, (other_lib, other_model, _) in fmus.items():  # a state of each other model
        if name != model_name:
            other = Instance(other_lib, other_model, b"other")
            state = ctypes.c_void_p()
            other.call("fmi2GetFMUstate", ctypes.byref(state))
            others[name] = (other, state)
    trial = Trial(lib, model, others, rng, fields)
    try:
        trial.run(calls)
    finally:
        stats.update(trial.stats)
    for other, state in others.values():
        other.call("fmi2FreeFMUstate", ctypes.byref(state))
        other.free()


# ----------------------------------------------------------------------- the runner


def run_in_child(fmus: dict[str, tuple], seed: int, model: str, calls: int, timeout: float,
                 stats: dict[str, list[int]]) -> tuple[str, str]:
    """Run one trial in a forked child: ('ok' | 'crash' | 'hang' | 'fail', detail); the
    child's status counts are added to ``stats``."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report through the pipe, never return into the parent's code
        os.close(read_end)
        code, detail, child_stats = 0, "", {}
        try:
            run_trial(fmus, seed, model, calls, child_stats)
        except TrialError as failure:
            code, detail = 3, str(failure)
        except BaseException as error:  # noqa: BLE001 (a driver bug is a failure too)
            code, detail = 4, f"{type(error).__name__}: {error}"
        report = json.dumps({"detail": detail[:4000], "stats": child_stats}).encode()
        for k in range(0, len(report), 4096):
            os.write(write_end, report[k:k + 4096])
        os._exit(code)
    os.close(write_end)
    deadline = time.monotonic() + timeout
    chunks = []
    while True:
        remaining = deadline - time.monotonic()
        ready, _, _ = select.select([read_end], [], [], max(0.0, remaining))
        if not ready:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            os.close(read_end)
            return "hang", f"no end within {timeout} s"
        chunk = os.read(read_end, 4096)
        if not chunk:
            break
        chunks.append(chunk)
    os.close(read_end)
    _, status = os.waitpid(pid, 0)
    detail = ""
    try:
        report = json.loads(b"".join(chunks).decode(errors="replace"))
        detail = report["detail"]
        for function, counts in report["stats"].items():
            total = stats.setdefault(function, [0] * 5)
            for k in range(5):
                total[k] += counts[k]
    except ValueError:  # the child died before it could report
        pass
    if os.WIFSIGNALED(status):
        return "crash", f"signal {os.WTERMSIG(status)}"
    code = os.WEXITSTATUS(status)
    if code == 0:
        return "ok", ""
    if code in (3, 4):
        return "fail", detail
    return "crash", f"exit code {code} (a sanitizer report?)"


def check_layout(lib, model: Model, size: int) -> None:
    inst = Instance(lib, model, b"layout")
    state, real_size = ctypes.c_void_p(), ctypes.c_size_t()
    inst.call("fmi2GetFMUstate", ctypes.byref(state))
    inst.call("fmi2SerializedFMUstateSize", state, ctypes.byref(real_size))
    inst.call("fmi2FreeFMUstate", ctypes.byref(state))
    inst.free()
    if real_size.value != size:
        raise SystemExit(f"{model.name}: the fuzz driver's state layout ({size} bytes) does not "
                         f"match the FMU's serialized state ({real_size.value} bytes)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fmu_dir", type=Path)
    parser.add_argument("--trials", type=int, default=60, help="trials per model")
    parser.add_argument("--calls", type=int, default=40, help="random calls per trial")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=10.0, help="per trial (s)")
    args = parser.parse_args()
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fmi-fuzz-") as tmp:
        fmus = {}
        for name in MODELS:
            model = load_model(args.fmu_dir / f"{name}.fmu", Path(tmp) / name)
            lib = bind(model.library)
            fields, size = state_fields(model)
            check_layout(lib, model, size)
            field_groups(name, fields)
            fmus[name] = (lib, model, fields)
        counts = {"ok": 0, "crash": 0, "hang": 0, "fail": 0}
        problems, stats = [], {}
        for k in range(args.trials):
            for m, name in enumerate(MODELS):
                seed = args.seed * 1_000_003 + 3 * k + m
                outcome, detail = run_in_child(fmus, seed, name, args.calls, args.timeout,
                                               stats)
                counts[outcome] += 1
                if outcome != "ok":
                    problems.append({"model": name, "seed": seed, "outcome": outcome,
                                     "detail": detail})
    statuses = {f: dict(zip(("ok", "warning", "discard", "error", "fatal"), c, strict=True))
                for f, c in sorted(stats.items())}
    print(json.dumps({"trials": args.trials * len(MODELS), "counts": counts,
                      "problems": problems[:20], "seconds": time.monotonic() - started,
                      "statuses": statuses}))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
