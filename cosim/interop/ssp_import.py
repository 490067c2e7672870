"""Run a plant given as an SSP archive (ours, or one a user edited in another tool).

``read_ssp`` reads ``SystemStructure.ssd`` from an ``.ssp``: the components and their FMUs, the
parameter values of each (``.ssv`` files and inline ``ssd:ParameterValues``, on the component
or on the system as ``component.variable``; later bindings over earlier ones and the system's
over the component's, as SSP 1.0 orders them) and the component-to-component connections.
``open_ssp_plant`` extracts the FMUs and opens one ``FmuBlock`` per component with those
parameters, in plant order, so that ``run_closed_loop(scenario, plant.fmu_paths,
blocks=plant.blocks)`` or ``CoSimulation(plant.blocks, plant.connections, ...)`` runs it.

The system's own connectors (``ssd:System/ssd:Connectors``, joined to components by connections
that omit ``startElement`` or ``endElement``) are its interface: ``SspSystem.inputs`` names the
component inputs each system input drives (our master drives them: they are the controller's
commands) and ``SspSystem.outputs`` the component output each system output shows.

Supported: FMU components in a flat system, parameter sets (Real, Integer, Boolean, with an
optional binding ``prefix``), connections without transformations, system connectors. Anything
else (nested systems, parameter mappings, linear transformations, a connection from a system
connector straight to another) raises ``SspError`` naming it.
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from lxml import etree

from cosim.run.master import Connection
from cosim.run.plant import MODEL_OF, PLANT_ORDER
from fmu.loading import FmuBlock
from lasersteer.errors import LasersteerError

__all__ = ["SspError", "SspPlant", "SspSystem", "open_ssp_plant", "read_ssp"]

Value = float | int | bool
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}


class SspError(LasersteerError, ValueError):
    """An SSP archive this master cannot run; the message names the file and the element."""


@dataclass
class SspSystem:
    """What ``SystemStructure.ssd`` describes."""

    name: str
    sources: dict[str, str]                       # archive path of each component's FMU
    parameters: dict[str, dict[str, Value]]       # by component, then variable name
    connections: list[Connection]
    step_size: float | None = None                # s, from the OSP fixed-step annotation
    stop_time: float | None = None                # s
    inputs: dict[str, list[str]] = field(default_factory=dict)   # system input -> "c.v" fed
    outputs: dict[str, str] = field(default_factory=dict)        # system output -> "c.v" shown


def _parse_value(where: str, node: etree._Element) -> Value:
    kind = etree.QName(node).localname
    text = node.get("value")
    if text is None:
        raise SspError(f"{where}: <ssv:{kind}> has no value attribute")
    try:
        if kind == "Real":
            return float(text)
        if kind == "Integer":
            return int(text)
        if kind == "Boolean":
            if text.strip() not in ("true", "false", "1", "0"):
                raise ValueError(text)
            return text.strip() in ("true", "1")
    except ValueError:
        raise SspError(f"{where}: {text!r} is not a valid {kind}") from None
    raise SspError(f"{where}: parameter type {kind} is not supported (Real, Integer, Boolean)")


def _parameter_set(where: str, root: etree._Element, prefix: str) -> dict[str, Value]:
    values = {}
    for parameter in root.findall("ssv:Parameters/ssv:Parameter", NS):
        name = parameter.get("name", "")
        typed = [c for c in parameter if isinstance(c.tag, str)]
        if not typed:
            raise SspError(f"{where}: parameter {name!r} has no value")
        if prefix and name.startswith(prefix):
            name = name[len(prefix):]
        values[name] = _parse_value(f"{where}: parameter {name!r}", typed[0])
    return values


def _bindings(ssp: Path, archive: zipfile.ZipFile, base: PurePosixPath,
              component: etree._Element) -> dict[str, Value]:
    """A component's parameter values; later bindings override earlier ones."""
    name = component.get("name")
    values: dict[str, Value] = {}
    for binding in component.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        if binding.find("ssd:ParameterMapping", NS) is not None:
            raise SspError(f"{ssp}: component {name!r}: parameter mappings are not supported")
        prefix = binding.get("prefix", "")
        source = binding.get("source")
        if source:
            member = str(base / source)
            try:
                root = etree.fromstring(archive.read(member))
            except KeyError:
                raise SspError(f"{ssp}: component {name!r} binds {source!r}, which is not in "
                               "the archive") from None
            values |= _parameter_set(f"{ssp}:{member}", root, prefix)
        for inline in binding.findall("ssd:ParameterValues/ssv:ParameterSet", NS):
            values |= _parameter_set(f"{ssp}: component {name!r}", inline, prefix)
    return values


def _apply_system_bindings(ssp: Path, values: dict[str, Value],
                           parameters: dict[str, dict[str, Value]]) -> None:
    """System-level values, named ``component.variable``; they take precedence (SSP 1.0:
    the source higher in the hierarchy wins)."""
    for dotted, value in values.items():
        component, _, name = dotted.partition(".")
        if component not in parameters or not name:
            raise SspError(f"{ssp}: system parameter {dotted!r} must be named "
                           f"<component>.<variable> with a component among "
                           f"{sorted(parameters)}")
        parameters[component][name] = value


@dataclass
class _Wiring:
    """A system's connections: component to component, and to its own connectors."""

    connections: list[Connection] = field(default_factory=list)
    inputs: dict[str, list[str]] = field(default_factory=dict)
    outputs: dict[str, str] = field(default_factory=dict)


def _system_connectors(system: etree._Element) -> dict[str, str]:
    """The system's own connectors: kind by name."""
    return {c.get("name"): c.get("kind")
            for c in system.findall("ssd:Connectors/ssd:Connector", NS)}


def _wire_port(ssp: Path, text: str, wiring: _Wiring, ports: dict[str, str],
               start: str | None, start_var: str, end: str | None, end_var: str) -> None:
    """A connection between a system connector and a component's connector."""
    port, kind, inner = ((start_var, "input", f"{end}.{end_var}") if start is None
                         else (end_var, "output", f"{start}.{start_var}"))
    if start is None and end is None:
        raise SspError(f"{ssp}: connection {text} joins two system connectors; not supported")
    if ports.get(port) not in (kind, "inout"):
        raise SspError(f"{ssp}: connection {text}: the system has no {kind} connector "
                       f"{port!r} (ssd:System/ssd:Connectors)")
    if kind == "input":
        wiring.inputs.setdefault(port, []).append(inner)
    else:
        wiring.outputs[port] = inner


def _connections(ssp: Path, system: etree._Element, names: set[str]) -> _Wiring:
    wiring, ports = _Wiring(), _system_connectors(system)
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        start, end = c.get("startElement"), c.get("endElement")
        start_var, end_var = c.get("startConnector"), c.get("endConnector")
        text = f"{start or '(system)'}.{start_var} -> {end or '(system)'}.{end_var}"
        if any(e is not None and e not in names for e in (start, end)):
            raise SspError(f"{ssp}: connection {text} must join components (startElement "
                           f"and endElement among {sorted(names)}) or a system connector")
        if any(isinstance(child.tag, str) and etree.QName(child).localname.endswith(
                "Transformation") for child in c):
            raise SspError(f"{ssp}: connection {text} has a transformation; not supported")
        if start is None or end is None:
            _wire_port(ssp, text, wiring, ports, start, start_var, end, end_var)
        else:
            wiring.connections.append(Connection(f"{start}.{start_var}", f"{end}.{end_var}"))
    return wiring


def _experiment(root: etree._Element) -> tuple[float | None, float | None]:
    experiment = root.find("ssd:DefaultExperiment", NS)
    if experiment is None:
        return None, None
    stop = experiment.get("stopTime")
    algorithm = experiment.find(".//osp:FixedStepAlgorithm", NS)
    step = algorithm.get("baseStepSize") if algorithm is not None else None
    return (float(step) if step else None), (float(stop) if stop else None)


def read_ssp(ssp: Path) -> SspSystem:
    """Components, parameter values, connections and experiment of an ``.ssp`` archive."""
    ssp = Path(ssp)
    try:
        with zipfile.ZipFile(ssp) as archive:
            try:
                root = etree.fromstring(archive.read("SystemStructure.ssd"))
            except KeyError:
                raise SspError(f"{ssp} has no SystemStructure.ssd") from None
            system = root.find("ssd:System", NS)
            if system is None:
                raise SspError(f"{ssp}: SystemStructure.ssd has no ssd:System")
            if system.find("ssd:Elements/ssd:System", NS) is not None:
                raise SspError(f"{ssp}: nested systems are not supported")
            components = system.findall("ssd:Elements/ssd:Component", NS)
            base = PurePosixPath(".")
            sources = {c.get("name"): c.get("source") for c in components}
            parameters = {c.get("name"): _bindings(ssp, archive, base, c) for c in components}
            _apply_system_bindings(ssp, _bindings(ssp, archive, base, system), parameters)
    except (zipfile.BadZipFile, etree.XMLSyntaxError) as error:
        raise SspError(f"{ssp} is not a readable SSP archive: {error}") from None
    step, stop = _experiment(root)
    wiring = _connections(ssp, system, set(sources))
    return SspSystem(root.get("name", ssp.stem), sources, parameters, wiring.connections, step,
                     stop, wiring.inputs, wiring.outputs)


@dataclass
class SspPlant:
    """The plant of an SSP, opened: blocks in plant order, ready for the master."""

    system: SspSystem
    blocks: list[FmuBlock]
    fmu_paths: dict[str, Path]            # by model name, as ``run_closed_loop`` takes them
    connections: list[Connection]
    _folder: Path | None = field(default=None, repr=False)

    @property
    def parameters(self) -> dict[str, dict[str, Value]]:
        return self.system.parameters

    def close(self) -> None:
        """Free the blocks and remove the extracted FMUs."""
        for block in self.blocks:
            block.close()
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
            self._folder = None

    def __enter__(self) -> SspPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _extract(ssp: Path, system: SspSystem, folder: Path) -> dict[str, Path]:
    """Each component's FMU, extracted once per archive member."""
    paths = {}
    with zipfile.ZipFile(ssp) as archive:
        for name, source in system.sources.items():
            member = str(PurePosixPath(source))
            if member not in archive.namelist():
                raise SspError(f"{ssp}: component {name!r} source {source!r} is not in the "
                               "archive (only FMUs inside the .ssp are supported)")
            target = folder / member
            if not target.exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(archive.read(member))
            paths[name] = target
    return paths


def open_ssp_plant(ssp: Path) -> SspPlant:
    """Open the plant of ``ssp``: one FmuBlock per component with its SSP parameter values.

    The components must be our plant's instances (mirror, target, left, right); the blocks come
    in that order. The returned ``fmu_paths`` (by model name) point at the extracted FMUs.

    Raises
    ------
    SspError
        The archive is unreadable, misses a plant instance, or uses unsupported SSP features.
    KeyError
        A parameter names no variable of its FMU.
    fmu.loading.FmuCallError
        An FMU refuses to instantiate.
    """
    ssp = Path(ssp)
    system = read_ssp(ssp)
    missing = [n for n in PLANT_ORDER if n not in system.sources]
    if missing:
        raise SspError(f"{ssp}: components {missing} are missing; the plant needs "
                       f"{list(PLANT_ORDER)}")
    folder = Path(tempfile.mkdtemp(prefix="lasersteer-ssp-"))
    blocks: list[FmuBlock] = []
    try:
        paths = _extract(ssp, system, folder)
        for name in PLANT_ORDER:
            blocks.append(FmuBlock(paths[name], name, system.parameters.get(name, {})))
    except BaseException:
        for block in blocks:
            block.close()
        shutil.rmtree(folder, ignore_errors=True)
        raise
    fmu_paths = {MODEL_OF[n]: paths[n] for n in PLANT_ORDER}
    return SspPlant(system, blocks, fmu_paths, system.connections, folder)
