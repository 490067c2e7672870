"""One table per model: the variables of an FMU, from which both the C header and the XML come.

Each model folder holds ``variables.toml``. The build turns it into ``variables.h`` (value
references, the flat ``Variables`` struct, start values and the range table the C core checks)
and ``modelDescription.xml``, so the two can never disagree.

Array variables (``count = "markers"``) are repeated ``marker_count`` times; their name holds
``{i}`` (1-based) and element ``i`` has value reference ``vr + i - 1``.
"""

from __future__ import annotations

import math
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from lasersteer.errors import LasersteerError

__all__ = ["ModelSpec", "Variable", "load_spec", "render_header", "render_model_description"]

TYPES = ("Real", "Integer", "Boolean")
CAUSALITIES = ("parameter", "input", "output", "independent")
MAX_ARRAY_STRIDE = 1000  # element VRs of one array never reach the next array's base

# (unit name, {base unit exponents}) declared in every model description that uses them
UNITS = {
    "m": {"m": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "m/s": {"m": 1, "s": -1},
    "px": {},
    "1": {},
}


class SpecError(LasersteerError, ValueError):
    """A ``variables.toml`` that cannot describe a model."""


@dataclass
class Variable:
    """One scalar or array variable of a model, as written in ``variables.toml``."""

    name: str
    vr: int
    type: str
    causality: str
    description: str
    unit: str | None = None
    start: float | int | bool | str | None = None
    min: float | str | None = None   # a number, or "markers" for the build's marker count
    max: float | str | None = None
    variability: str | None = None
    count: str | None = None  # None for scalars, "markers" for per-marker arrays
    c_name: str = ""

    @property
    def is_array(self) -> bool:
        return self.count is not None

    def element_names(self, marker_count: int) -> list[str]:
        if not self.is_array:
            return [self.name]
        return [self.name.format(i=i) for i in range(1, marker_count + 1)]

    def start_values(self, marker_count: int) -> list[float | int | bool] | None:
        """Start value of each element; a string start is evaluated per element (``i``, ``N``)."""
        if self.start is None:
            return None
        n = marker_count if self.is_array else 1
        if isinstance(self.start, str):
            env = {"pi": math.pi, "N": marker_count, "math": math}
            return [eval(self.start, {"__builtins__": {}}, {**env, "i": i})  # noqa: S307
                    for i in range(1, n + 1)]
        return [self.start] * n


@dataclass
class ModelSpec:
    """A whole model: identifier, token, default experiment and variables."""

    identifier: str
    description: str
    instantiation_token: str
    default_step: float
    stop_time: float
    variables: list[Variable] = field(default_factory=list)
    uses_markers: bool = False

    def scalar_count(self, marker_count: int) -> int:
        return sum(len(v.element_names(marker_count)) for v in self.variables)


def load_spec(path: Path) -> ModelSpec:
    """Read and check ``variables.toml``; raise SpecError naming the variable and field."""
    with open(path, "rb") as f:
        data = tomllib.load(f)
    model = data.get("model", {})
    for key in ("identifier", "description", "instantiation_token", "default_step", "stop_time"):
        if key not in model:
            raise SpecError(f"{path}: [model].{key} is missing")
    uuid.UUID(model["instantiation_token"].strip("{}"))
    spec = ModelSpec(
        identifier=model["identifier"],
        description=model["description"],
        instantiation_token=model["instantiation_token"],
        default_step=float(model["default_step"]),
        stop_time=float(model["stop_time"]),
    )
    seen_vr: dict[int, str] = {}
    for raw in data.get("variable", []):
        var = _parse_variable(path, raw)
        span = MAX_ARRAY_STRIDE if var.is_array else 1
        for vr in range(var.vr, var.vr + span):
            if vr in seen_vr:
                raise SpecError(f"{path}: value reference {vr} of '{var.name}' is already "
                                f"used by '{seen_vr[vr]}'")
            seen_vr[vr] = var.name
        spec.variables.append(var)
        spec.uses_markers |= var.is_array
    return spec


def _parse_variable(path: Path, raw: dict) -> Variable:
    known = set(Variable.__dataclass_fields__) - {"c_name"}
    unknown = set(raw) - known
    if unknown:
        raise SpecError(f"{path}: variable '{raw.get('name')}' has unknown keys {sorted(unknown)}")
    var = Variable(**raw)
    if var.type not in TYPES:
        raise SpecError(f"{path}: variable '{var.name}'.type must be one of {TYPES}, "
                        f"got '{var.type}'")
    if var.causality not in CAUSALITIES:
        raise SpecError(f"{path}: variable '{var.name}'.causality must be one of "
                        f"{CAUSALITIES}, got '{var.causality}'")
    if var.unit is not None and var.unit not in UNITS:
        raise SpecError(f"{path}: variable '{var.name}'.unit must be one of {sorted(UNITS)}, "
                        f"got '{var.unit}'")
    if var.count not in (None, "markers"):
        raise SpecError(f"{path}: variable '{var.name}'.count must be 'markers', got '{var.count}'")
    if var.is_array != ("{i}" in var.name):
        raise SpecError(f"{path}: variable '{var.name}' must contain '{{i}}' exactly when it "
                        "has count = 'markers'")
    if var.causality in ("parameter", "input") and var.start is None:
        raise SpecError(f"{path}: {var.causality} '{var.name}' needs a start value")
    for bound in (var.min, var.max):
        if isinstance(bound, str) and bound != "markers":
            raise SpecError(f"{path}: variable '{var.name}' bound must be a number or "
                            f"'markers', got '{bound}'")
    var.c_name = var.name.replace("_{i}_", "_").replace("{i}", "")
    if var.variability is None:
        var.variability = _default_variability(var)
    return var


def _default_variability(var: Variable) -> str:
    if var.causality == "parameter":
        return "fixed"
    if var.causality == "independent":
        return "continuous"
    return "continuous" if var.type == "Real" else "discrete"


# ---------------------------------------------------------------------------- C header

_C_TYPES = {"Real": "fmi2Real", "Integer": "fmi2Integer", "Boolean": "fmi2Boolean"}
_C_ENUM = {"Real": "TYPE_REAL", "Integer": "TYPE_INTEGER", "Boolean": "TYPE_BOOLEAN"}


def render_header(spec: ModelSpec, marker_count: int) -> str:
    """The C header ``variables.h`` for ``spec`` with ``marker_count`` markers."""
    lines = [
        "/* Generated from variables.toml by fmu/spec.py; do not edit. */",
        "#ifndef VARIABLES_H",
        "#define VARIABLES_H",
        "",
        "#include <stddef.h>",
        '#include "fmi2Functions.h"',
        '#include "fmu_variables.h"',
        "",
        f"#define MODEL_IDENTIFIER {spec.identifier}",
        f'#define INSTANTIATION_TOKEN "{spec.instantiation_token}"',
        f"#define MARKER_COUNT {marker_count}",
        "",
        "typedef enum {",
    ]
    lines += [f"    vr_{v.c_name} = {v.vr}," for v in spec.variables]
    lines += ["} ValueReference;", "", "typedef struct {"]
    for v in spec.variables:
        dim = "[MARKER_COUNT]" if v.is_array else ""
        lines.append(f"    {_C_TYPES[v.type]} {v.c_name}{dim};")
    lines += ["} Variables;", "", "static const VariableInfo VARIABLE_TABLE[] = {"]
    for v in spec.variables:
        lines.append("    {" + ", ".join([
            f"vr_{v.c_name}",
            "MARKER_COUNT" if v.is_array else "1",
            _C_ENUM[v.type],
            f"CAUSALITY_{v.causality.upper()}",
            "1" if v.variability == "tunable" else "0",
            f"offsetof(Variables, {v.c_name})",
            _c_bound(v.min, "-HUGE_VAL"),
            _c_bound(v.max, "HUGE_VAL"),
            f'"{v.name}"',
        ]) + "},")
    lines += ["};", "",
              "#define VARIABLE_COUNT (sizeof(VARIABLE_TABLE) / sizeof(VARIABLE_TABLE[0]))", ""]
    lines += _render_start_values(spec, marker_count)
    lines += ["", "#endif /* VARIABLES_H */", ""]
    return "\n".join(lines)


def _c_bound(value: float | str | None, default: str) -> str:
    if value is None:
        return default
    return "MARKER_COUNT" if value == "markers" else repr(float(value))


def _render_start_values(spec: ModelSpec, marker_count: int) -> list[str]:
    lines = ["static inline void setStartValues(Variables *v) {"]
    for var in spec.variables:
        starts = var.start_values(marker_count)
        if starts is None:
            continue
        if not var.is_array:
            lines.append(f"    v->{var.c_name} = {_c_literal(var, starts[0])};")
        elif len(set(starts)) == 1:
            lines.append(f"    for (size_t i = 0; i < MARKER_COUNT; i++) "
                         f"v->{var.c_name}[i] = {_c_literal(var, starts[0])};")
        else:
            values = ", ".join(_c_literal(var, s) for s in starts)
            ctype = _C_TYPES[var.type]
            lines.append(f"    {{ static const {ctype} s[MARKER_COUNT] = {{{values}}};")
            lines.append("      for (size_t i = 0; i < MARKER_COUNT; i++) "
                         f"v->{var.c_name}[i] = s[i]; }}")
    lines.append("}")
    return lines


def _c_literal(var: Variable, value: float | int | bool) -> str:
    if var.type == "Real":
        return repr(float(value))
    if var.type == "Boolean":
        return "fmi2True" if value else "fmi2False"
    return str(int(value))


# ----------------------------------------------------------------------------- XML

def render_model_description(spec: ModelSpec, marker_count: int, source_files: list[str],
                             generation_tool: str) -> str:
    """``modelDescription.xml`` (FMI 2.0 Co-Simulation) for ``spec``."""
    scalars, outputs = _render_scalars(spec, marker_count)
    units = sorted({v.unit for v in spec.variables if v.unit})
    xml = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiModelDescription fmiVersion="2.0"',
        f'  modelName={quoteattr(spec.identifier)}',
        f'  guid={quoteattr(spec.instantiation_token)}',
        f'  description={quoteattr(spec.description)}',
        f'  generationTool={quoteattr(generation_tool)}',
        '  variableNamingConvention="flat"',
        '  numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{spec.identifier}"'
        ' canHandleVariableCommunicationStepSize="true"'
        ' canGetAndSetFMUstate="true" canSerializeFMUstate="true"'
        ' canNotUseMemoryManagementFunctions="false" canBeInstantiatedOnlyOncePerProcess="false"'
        ' needsExecutionTool="false" providesDirectionalDerivative="false">',
        "    <SourceFiles>",
        *[f'      <File name="{name}"/>' for name in source_files],
        "    </SourceFiles>",
        "  </CoSimulation>",
        "  <UnitDefinitions>",
        *[_render_unit(u) for u in units],
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logStatusError" description="Errors: bad parameters, illegal calls"/>',
        '    <Category name="logStatusWarning" description="Warnings"/>',
        '    <Category name="logEvents" description="Initialization, frames, saturation"/>',
        '    <Category name="logCalls" description="Every FMI call"/>',
        "  </LogCategories>",
        f'  <DefaultExperiment startTime="0" stopTime="{spec.stop_time!r}"'
        f' stepSize="{spec.default_step!r}"/>',
        "  <ModelVariables>",
        *scalars,
        "  </ModelVariables>",
        "  <ModelStructure>",
        "    <Outputs>",
        *[f'      <Unknown index="{i}"/>' for i in outputs],
        "    </Outputs>",
        "    <InitialUnknowns>",
        *[f'      <Unknown index="{i}"/>' for i in outputs],
        "    </InitialUnknowns>",
        "  </ModelStructure>",
        "</fmiModelDescription>",
        "",
    ]
    return "\n".join(xml)


def _render_unit(name: str) -> str:
    base = UNITS[name]
    if not base:
        return f'    <Unit name="{name}"/>'
    attrs = " ".join(f'{k}="{e}"' for k, e in base.items())
    return f'    <Unit name="{name}"><BaseUnit {attrs}/></Unit>'


def _render_scalars(spec: ModelSpec, marker_count: int) -> tuple[list[str], list[int]]:
    lines: list[str] = []
    outputs: list[int] = []
    index = 0
    for var in spec.variables:
        starts = var.start_values(marker_count)
        for k, name in enumerate(var.element_names(marker_count)):
            index += 1
            if var.causality == "output":
                outputs.append(index)
            start = None if starts is None else starts[k]
            desc = var.description.format(i=k + 1) if var.is_array else var.description
            lines.append(_render_scalar(var, name, var.vr + k, desc, start, marker_count))
    return lines, outputs


def _render_scalar(var: Variable, name: str, vr: int, description: str,
                   start: float | int | bool | None, marker_count: int) -> str:
    head = (f'    <ScalarVariable name={quoteattr(name)} valueReference="{vr}"'
            f' causality="{var.causality}" variability="{var.variability}"')
    if var.causality == "output":
        head += ' initial="calculated"'
    head += f" description={quoteattr(description)}>"
    attrs = []
    if var.unit and var.type == "Real":
        attrs.append(f'unit="{var.unit}"')
    if start is not None:
        attrs.append(f'start="{_xml_literal(var, start)}"')
    for bound in ("min", "max"):
        value = getattr(var, bound)
        if value is not None and var.type != "Boolean":
            value = marker_count if value == "markers" else value
            attrs.append(f'{bound}="{_xml_literal(var, value)}"')
    return f"{head}<{var.type} {' '.join(attrs)}/></ScalarVariable>".replace(" />", "/>")


def _xml_literal(var: Variable, value: float | int | bool) -> str:
    if var.type == "Boolean":
        return "true" if value else "false"
    if var.type == "Integer":
        return str(int(value))
    return repr(float(value))
