"""``docs/export.md``: generated from the FMUs' model descriptions, the plant's interface, the
snippets the tests run (``cosim.interop.export_snippets``) and the tool versions pinned in
``pyproject.toml``, so that none of it can drift. A test compares the committed file with
``render_export_docs()``."""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from xml.sax.saxutils import escape

from fmpy import read_model_description

from controllers.native import CONTROLLER_MODEL
from cosim.interop import export_snippets as snippets
from cosim.interop.export import (
    CLOSED_LOOP_OUTPUTS,
    COMPONENTS_SUFFIX,
    CONTROLLER,
    DOCS_PATH,
    PLANT_INPUTS,
    PLANT_OUTPUTS,
    controller_connections,
    port_name,
)
from cosim.run.plant import MODEL_OF, PLANT_ORDER, marker_count_of, plant_connections
from fmu.build import MODEL_NAMES, REPO_ROOT, build_fmu, build_fmus

__all__ = ["TESTED_TOOLS", "render_export_docs", "tool_versions", "write_export_docs"]

DOCS_SCENARIO = "paper-static-helix"
DOCS_STOP, DOCS_STEP = 8.0, 0.005     # that scenario's duration and step size
# (package pinned in the test extras, what we run, how it compares with our master)
TESTED_TOOLS = (
    ("fmpy", "FMPy `fmpy.ssp.simulate_ssp`", "`<scenario>.ssp`, driven through `input=`",
     "from the cameras' first frame after initialization on, fed its effective inputs (below): "
     "spots within 3e-13 px, Booleans equal"),
    ("fmu-manipulation-toolbox", "fmu-manipulation-toolbox: FMI checker, container",
     "the FMUs (checker); a container of a baked `<scenario>.ssp`, run in FMPy",
     "checker: no semantic error against FMI 2.0; container: bit-identical (with the "
     "mirror's inputs set during initialization, as `simulate_fmu` does)"),
    ("ecospy", "ecos 0.7.2 (`ecospy`)", "`<scenario>.components.ssp`, `init(parameter_set=...)`",
     "spots and Booleans bit-identical, mirror angles within 1 ulp"),
    ("libcosimpy", "OSP libcosim 0.11.2 (`libcosimpy`)",
     "`<scenario>.components.ssp` and `OspSystemStructure.xml`",
     "spots and Booleans bit-identical, mirror angles within 1 ulp"),
    ("pyssp-standard", "pyssp-standard", "both archives: the `.ssd` and every `.ssv`",
     "valid against the SSP 1.0 schemas (XSD 1.1 for the SSD)"),
)


# the closed loop: (tool, what runs, the oracle, agreement) as tests/test_closed_loop_export.py
# and tests/test_controller_fmu.py hold it (bound; measured)
CLOSED_LOOP_AGREEMENT = (
    ("OSP libcosim", "`<scenario>.components.ssp` and `OspSystemStructure.xml`",
     "our master, `scheme=\"jacobi\"`, `loop_delay` = one step",
     "mirror angles within 1e-11 rad (measured 1.8e-13 on paper-static-helix, 1.3e-12 on "
     "paper-deformable), spots within 1e-8 px (1.1e-10, 8e-10), the same commands and "
     "finishing frame; both scenes to the end of the path"),
    ("ecos", "`<scenario>.components.ssp`", "the same",
     "the same bounds (measured 3.9e-13 and 1.5e-12 rad, 3.6e-10 and 1.3e-9 px), both scenes "
     "to the end of the path"),
    ("FMPy `simulate_ssp`", "`<scenario>.ssp`",
     "the same, the Python controller holding its first frame (above)",
     "the same bounds (measured 1.9e-13 rad, 1.9e-10 px), the mirror from step 1 and the "
     "cameras from their first new frame on; paper-static-helix to the end of the path, "
     "paper-deformable's first 25 frames (FMPy's Python loop takes 7 ms a step)"),
    ("our master with the FMU as its controller", "Gauss-Seidel, as `lasersteer run`",
     "the Python controller's run",
     "mirror angles within 1e-11 rad (measured 9e-14 on paper-static-helix, 2.2e-12 on "
     "paper-deformable)"),
    ("the FMU fed the Python controller's observations", "frame by frame",
     "the Python controller's commands",
     "within 1e-9 of the typical tilt step (measured 1.2e-13 rad), 1e-8 in the noisy regime "
     "with the self-calibration (8e-12 rad); events and finishing frame identical"),
)


def tool_versions(pyproject: Path | None = None) -> dict[str, str]:
    """The versions pinned (``name==version``) in the ``test`` extras of ``pyproject.toml``."""
    with open(pyproject or REPO_ROOT / "pyproject.toml", "rb") as f:
        extras = tomllib.load(f)["project"]["optional-dependencies"]["test"]
    pins = (re.fullmatch(r"([A-Za-z0-9_.-]+)==([^;\s]+)", e.replace(" ", "")) for e in extras)
    return {m.group(1).lower(): m.group(2) for m in pins if m}


# --------------------------------------------------------------------------- tables

def _group(name: str) -> str:
    """``marker_17_x`` -> ``marker_<i>_x`` (``left_marker_17_u`` -> ``left_marker_<i>_u``): one
    row per array."""
    return re.sub(r"^((?:left_|right_)?)marker_\d+_", r"\1marker_<i>_", name)


def _table(fmu: Path, causality: str, marker_count: int) -> list[str]:
    rows, seen = [], set()
    for v in read_model_description(str(fmu)).modelVariables:
        if v.causality != causality or _group(v.name) in seen:
            continue
        seen.add(_group(v.name))
        grouped = _group(v.name) != v.name
        start = "" if v.start is None or grouped else str(v.start)
        desc = re.sub(r"\b([Mm]arker) \d+\b", r"\1 i", v.description or "")
        if grouped:
            desc += f" (i = 1..{marker_count})"
        bounds = "" if v.min is None and v.max is None else f"[{v.min or ''}, {v.max or ''}]"
        rows.append(f"| `{_group(v.name)}` | {v.type} | {v.unit or ''} | {start} | {bounds} | "
                    f"{escape(desc).replace('|', '/')} |")
    head = ["| name | type | unit | start | range | description |", "|---|---|---|---|---|---|"]
    return head + rows if rows else ["(none)"]


def _fmu_section(model: str, fmu: Path, marker_count: int) -> list[str]:
    md = read_model_description(str(fmu))
    lines = [f"### {model}", "", md.description or "", "",
             f"Default experiment: step {md.defaultExperiment.stepSize} s, stop "
             f"{md.defaultExperiment.stopTime} s. Instances: "
             f"{', '.join(n for n in PLANT_ORDER if MODEL_OF[n] == model) or CONTROLLER} "
             f"({'the closed loop' if model == CONTROLLER_MODEL else 'the plant'}).", ""]
    for causality, title in (("input", "Inputs"), ("output", "Outputs"),
                             ("parameter", "Parameters")):
        lines += [f"#### {title}", "", *_table(fmu, causality, marker_count), ""]
    return lines


def _interface_table(fmu_paths: Mapping[str, Path]) -> list[str]:
    variables = {m: {v.name: v for v in read_model_description(str(p)).modelVariables}
                 for m, p in fmu_paths.items()}
    rows = ["| system connector | kind | component connector | type | unit |",
            "|---|---|---|---|---|"]
    for kind, ports in (("input", PLANT_INPUTS), ("output", PLANT_OUTPUTS)):
        for element, connector in ports:
            v = variables[MODEL_OF[element]][connector]
            rows.append(f"| `{port_name(element, connector)}` | {kind} | "
                        f"`{element}.{connector}` | {v.type} | {v.unit or ''} |")
    return rows


def _closed_loop_interface(fmu_paths: Mapping[str, Path], controller: Path) -> list[str]:
    variables = {m: {v.name: v for v in read_model_description(str(p)).modelVariables}
                 for m, p in {**fmu_paths, CONTROLLER_MODEL: controller}.items()}
    models = {**MODEL_OF, CONTROLLER: CONTROLLER_MODEL}
    rows = ["| system connector | component connector | type | unit |", "|---|---|---|---|"]
    for element, connector in CLOSED_LOOP_OUTPUTS:
        v = variables[models[element]][connector]
        rows.append(f"| `{port_name(element, connector)}` | `{element}.{connector}` | {v.type} | "
                    f"{v.unit or ''} |")
    return rows


def _closed_loop_table() -> list[str]:
    rows = ["| tool | what runs | oracle | agreement |", "|---|---|---|---|"]
    rows += [f"| {tool} | {what} | {oracle} | {agreement} |"
             for tool, what, oracle, agreement in CLOSED_LOOP_AGREEMENT]
    return rows


def _tools_table() -> list[str]:
    versions = tool_versions()
    rows = ["| tool | version | what runs | agreement with our master |", "|---|---|---|---|"]
    for package, tool, what, agreement in TESTED_TOOLS:
        rows.append(f"| {tool} | {package} {versions.get(package, '(not pinned)')} | {what} | "
                    f"{agreement} |")
    return rows


def _code(snippet) -> list[str]:
    text = snippets.render(snippet, folder="DIR", scenario=DOCS_SCENARIO, stop=DOCS_STOP,
                           step=DOCS_STEP)
    return ["```python", *text.rstrip("\n").split("\n"), "```"]


# ----------------------------------------------------------------------------- text

_HEAD = """# Exporting the plant, and the closed loop, to other tools

<!-- Generated by cosim.interop.export_docs from the FMUs' model descriptions,
cosim.interop.export_snippets and the versions pinned in pyproject.toml; do not edit by hand: run
`python -c "from cosim.interop.export import write_export_docs; write_export_docs()"`.
A test checks that this file matches them; the tests run every snippet below. -->

```
lasersteer export <scenario> --out DIR [--closed-loop] [--bake-parameters] [--set KEY=VALUE ...]
```

writes, for one scenario (with `--closed-loop`, the controller too: [the closed
loop](#the-closed-loop-plant-and-controller)):

| file | what |
|---|---|
| `DIR/<scenario>.ssp` | SSP 1.0, a system with an interface (below); FMUs, `.ssv` sets |
| `DIR/<scenario>{components}` | the same without system connectors: libcosim, ecos |
| `DIR/OspSystemStructure.xml` | the same system for OSP tools; it loads the FMUs from `DIR/fmu/` |
| `DIR/fmu/*.fmu` | the plant FMUs (FMI 2.0 Co-Simulation, linux64 binary and C sources inside) |
| `DIR/parameters/*.ssv` | the scenario's parameter values, one set per instance |
| `DIR/README.txt` | the inputs to drive, the outputs to read, the units |

The system is mirror -> target -> left and right cameras ({connections} component-to-component
connections for {markers} markers). Only the mirror's four inputs are open: your controller
drives `mirror.target_a`, `mirror.target_b` (rad) and `mirror.velocity_a`, `mirror.velocity_b`
(rad/s), and reads the cameras' `spot_u`, `spot_v`, `marker_<i>_u`, `marker_<i>_v` (px). In
`<scenario>.ssp` they are the system's connectors, each joined to its component connector:

{interface}

Why two archives: SSP 1.0 joins a system's connectors to its components with connections that
omit `startElement` or `endElement`. FMPy's SSP runner and the fmu-manipulation-toolbox need
them (FMPy crashes on an input left unconnected and is driven only through system inputs; the
container's inputs and outputs are the system's), while OSP libcosim 0.11 and ecos 0.7 refuse
any connection that does not name two components: libcosim with `No such node
(<xmlattr>.startElement)`, ecos with `No element named: `. The tests check both refusals.

Every component binds its own `resources/<instance>.ssv`; all four sets are named after the
scenario, because ecos groups parameter sets by name and applies one name per `init`.
libcosim applies each component's first set; FMPy's runner applies only a set passed to it,
with qualified names (see its snippet); the fmu-manipulation-toolbox reads no parameter sets.
By default the FMUs are the ones `lasersteer build-fmus` builds, with their own defaults. With
`--bake-parameters` they are rebuilt with the scenario's values as start values, both in
`modelDescription.xml` and compiled in, so a tool that ignores parameter sets still runs the
scenario's plant; the camera is then written twice, `PinholeCamera_left.fmu` and
`PinholeCamera_right.fmu`.

The default experiment is the scenario's: start 0, stop `scenario.duration`, fixed step
`scenario.step_size` (an OSP `FixedStepAlgorithm` annotation in the SSD, `BaseStepSize` in the
OSP file). A scenario whose values the FMUs refuse is reported and nothing is written; a failed
export leaves no folder behind. Our master also runs a plant given as an `.ssp`
(`cosim.interop.ssp_import.open_ssp_plant`), so export -> edit a parameter in another tool ->
import -> run works.

## Tools we test against

The suite (`tests/test_ssp_tools.py`, `tests/test_export.py`) runs each snippet below on a
0.5 s export of `{scenario}` and compares the outputs with our own master (Jacobi scheme, the
same FMUs, parameters and mirror commands); the left and right spots differ there as in our
run, so the parameter sets are applied. Versions are those pinned in the `test` extras.

{tools}

The tools step Jacobi-style, as our master's `scheme="jacobi"`, and call the same FMU
binaries with the same inputs; only the last bit of the communication point passed to `doStep`
differs (ecos and FMPy sum the steps, libcosim converts integer nanoseconds, our master takes
t0 + k h), and the mirror's slew limit sees it. The tests hold Reals to 1e-12 relative and
Booleans exactly; the table gives what that 0.5 s run measures.

FMPy's runner applies its inputs in its own way: it starts every connector at 0, so in the
first step the mirror gets target 0 with no slew limit and the cameras' first frame shows their
start inputs; and it copies the connections after the step, so an input given at time t reaches
the mirror one step later. The tests feed our master that effective command sequence (zeros,
then each command one step late). FMPy's `simulate_fmu`, which runs the container, sets the
inputs during initialization as well, so there the mirror starts at rest at `command(0)`.

## Using the export

The snippets drive the mirror with this `command(t)`; replace it with your controller.

```python
{commands}
```

Each snippet sets the tool's log level so that you see results, not traces (libcosim logs
every FMU call at trace level otherwise). Replace `DIR` with the export folder.

### FMPy (`pip install fmpy`): the SSP runner

"""

_CONTAINER = """
### fmu-manipulation-toolbox: one FMU of the whole plant

The container's inputs and outputs are the system connectors of `<scenario>.ssp`. It takes
no parameter sets, so build it from a `--bake-parameters` export (`BAKED` below:
`lasersteer export {scenario} --out BAKED --bake-parameters`); it is written beside the SSP
(`BAKED/{scenario}.fmu`) and runs in any FMI 2.0 importer, here FMPy. From the shell:
`fmucontainer -container {scenario}.ssp:{step} -fmu-directory BAKED` (it logs a warning for
each of the cameras' unread outputs). At its start the container prints three lines of its own
(its version, `[ERROR] Solver configure....` and its scheduling mode), whatever the log level;
they are harmless. The FMUs themselves pass its checker:
`fmutool -input DIR/fmu/MirrorS334.fmu -check` ("No semantic error against the FMI-2
standard").

"""

_ECOS = """
### ecos (`pip install ecospy`; needs `libtbb12`)

"""

_LIBCOSIM = """
### OSP libcosim (`pip install libcosimpy`), cosim CLI

"""

_CLOSED_LOOP = """
## The closed loop: plant and controller

```
lasersteer export <scenario> --closed-loop --out DIR [--bake-parameters] [--set KEY=VALUE ...]
```

adds the controller to the system: `DIR/fmu/{controller}.fmu`, the `learned-jacobian`
controller as a native C FMU (FMI 2.0 Co-Simulation, `models/{controller}`: a port of
`controllers/learned_jacobian.py` with its path curve, Jacobian estimators, noise measurement
and schedule, spot filter and self-calibration; nothing of Python is needed to load it, and
its C sources are inside, so it rebuilds on any platform), built with the scenario's settings
and rough calibration as its start values, and {connections} more connections: both cameras'
spots, visibility and markers and the mirror's measured tilts into it, its `MOV`/`VEL` command
out to the mirror's four inputs. Nothing is left open: the system's interface is outputs only.
Both archives, the OSP file, `parameters/controller.ssv` and `README.txt` are written as for
the plant. A scenario whose controller has no FMU (`paper`) or that has a
`scenario.loop_delay` is refused with the reason, and nothing is written.

{interface}

The controller computes one command per camera frame: at the first communication point at or
after each frame instant, from its inputs as set there; its outputs show it after that doStep
and hold until the next frame (no direct feedthrough: its outputs declare no dependencies).
`controller.finished` turns true at the end of the path; the command then holds the mirror
where it is. So the closed loop runs differently in the two kinds of master:

- Jacobi masters (libcosim, ecos, FMPy's SSP runner) read every input from the previous
  communication point: the cameras show the spot two steps late (mirror -> target -> camera)
  and a frame's command reaches the mirror one step after the frame. Our master runs exactly
  that loop with `run_closed_loop(..., scheme="jacobi")` and `scenario.loop_delay` = one step;
  it is not our default run: on paper-static-helix its e_w is 0.063 mm RMS against 0.0014 mm
  (both complete the path).
- Gauss-Seidel masters that step the controller before the mirror run our default loop, as
  `lasersteer run` does (tested with our own master stepping the FMU; OMSimulator, Simulink and
  Dymola order FMUs by their dependencies, not run here).
- FMPy's SSP runner starts every connector at 0 and sets no value during initialization: in
  its first step the mirror gets target 0 and the controller sees no markers, so it skips that
  frame (`controller.skipped_frames` = 1) and starts at frame 1, the mirror at its initial
  command from step 1 on.

What the tests hold (`tests/test_closed_loop_export.py`, `tests/test_controller_fmu.py`):

{agreement}

In the noisy regime, where the controller seeds from its self-calibrated model, the same runs
agree to 2.4e-11 rad (libcosim, the static helix with 1.44 px of uniform noise, measured; the
suite runs the tools on noise-free scenes and the FMU frame by frame on the noisy one).

Why not bit for bit: the plant FMUs are the same binaries, but the controller is C where the
Python controller is numpy and OpenBLAS, which sum and fuse (FMA) in their own orders; the
last bits of a command differ (1e-13 rad) and the loop carries them. In the noisy regime the
self-calibration's finite differences amplify them to 1e-9 of the seed.

### FMPy: the closed loop

"""

_CLOSED_ECOS = """
### ecos: the closed loop

"""

_CLOSED_LIBCOSIM = """
### OSP libcosim: the closed loop

"""

_CLOSED_OTHERS = """
In OMSimulator, `oms_importFile("DIR/<scenario>.ssp")` and `oms_simulate` run it with no input
to set (set the fixed step to the scenario's). In Simulink or Dymola, import the five FMUs and
wire them as the SSD lists (the controller's {connections} connections included); with a
fixed-step solver at the scenario's step the loop is that of our default master.

"""

_TAIL = """
libcosim's solver is Jacobi: every input is read from the previous communication point; the
step size comes from the SSD's annotation (or `from_ssp_file(path, step_size_ns)`). The cosim
command-line tool (not installed here) runs the folder: `cosim run DIR
--output-dir=DIR/results` (it reads `OspSystemStructure.xml`; `cosim help run` lists the begin
time and duration options).

## Other tools (instructions not run here: the tools are not installed)

### OpenModelica (OMSimulator)

`OMSimulator DIR/<scenario>.ssp` imports the archive with its parameter sets (or, in Python,
`oms_importFile("DIR/<scenario>.ssp")`); set the fixed step to the scenario's step size (see
`OMSimulator --help`, or `oms_setFixedStepSize`); the default log level shows no call traces.
Drive the system inputs (`mirror_target_a`, ...) with `oms_setReal` between `oms_stepUntil`
calls and read the system outputs (`left_spot_u`, ...) with `oms_getReal`, or connect your
controller to them in OMEdit (File > Open Model > the `.ssp`).

### Simulink (FMU Import block)

Add one FMU Import block per instance: `MirrorS334.fmu`, `DeformableTarget.fmu` and two
`PinholeCamera.fmu` blocks (left, right). Wire them as in the connection list above (the SSD is
the complete list). Enter the values of `DIR/parameters/<instance>.ssv` as the block parameters,
or export with `--bake-parameters` and use the baked FMUs as they are. Use a fixed-step solver
with the scenario's step size; drive the mirror block's four inputs and read the camera blocks'
`spot_u`, `spot_v`, `spot_visible` outputs with a To Workspace block. The FMUs carry a linux64
binary; on other platforms rebuild them from their sources first (`fmpy compile X.fmu`).

### Dymola

File > Import > FMU for each FMU (co-simulation), or import `<scenario>.ssp` where SSP import is
available; parameters as for Simulink (the `.ssv` files, or `--bake-parameters`). Sample the
cameras' outputs at their frame rate; they hold between frames.

## The FMUs: inputs, outputs and parameters

Tables generated from each FMU's `modelDescription.xml`; `marker_<i>_...` stands for the
{markers} per-marker variables (i = 1..{markers}). Units are SI; `px` is pixels, `1`
dimensionless.

"""


def _closed_code(snippet) -> list[str]:
    text = snippets.render(snippet, folder="DIR", scenario=DOCS_SCENARIO, stop=DOCS_STOP,
                           step=DOCS_STEP)
    return ["```python", *text.rstrip("\n").split("\n"), "```"]


def render_export_docs(fmu_paths: Mapping[str, Path] | None = None) -> str:
    """The text of ``docs/export.md``, generated from the FMUs' model descriptions (the plant's,
    and the controller's, built beside them when ``fmu_paths`` lacks it)."""
    fmu_paths = dict(fmu_paths or build_fmus())
    controller = fmu_paths.pop(CONTROLLER_MODEL, None) or build_fmu(
        CONTROLLER_MODEL, fmu_paths["MirrorS334"].parent,
        marker_count=marker_count_of(fmu_paths["DeformableTarget"]))
    markers = marker_count_of(fmu_paths["DeformableTarget"])
    commands = snippets.COMMANDS.template.rstrip("\n")
    head = _HEAD.format(connections=len(plant_connections(markers)), markers=markers,
                        components=COMPONENTS_SUFFIX, scenario=DOCS_SCENARIO,
                        interface="\n".join(_interface_table(fmu_paths)),
                        tools="\n".join(_tools_table()), commands=commands)
    lines = [head.rstrip("\n"), "", *_code(snippets.FMPY_SSP),
             _CONTAINER.format(scenario=DOCS_SCENARIO, step=DOCS_STEP).rstrip("\n"), "",
             *_code(snippets.CONTAINER), _ECOS.rstrip("\n"), "", *_code(snippets.ECOS),
             _LIBCOSIM.rstrip("\n"), "", *_code(snippets.LIBCOSIM),
             _TAIL.format(markers=markers).rstrip("\n").rsplit("\n## The FMUs", 1)[0].rstrip(),
             _CLOSED_LOOP.format(controller=CONTROLLER_MODEL,
                                 connections=len(controller_connections(markers)),
                                 interface="\n".join(_closed_loop_interface(fmu_paths,
                                                                            controller)),
                                 agreement="\n".join(_closed_loop_table())).rstrip("\n"), "",
             *_closed_code(snippets.CLOSED_FMPY), _CLOSED_ECOS.rstrip("\n"), "",
             *_closed_code(snippets.CLOSED_ECOS), _CLOSED_LIBCOSIM.rstrip("\n"), "",
             *_closed_code(snippets.CLOSED_LIBCOSIM),
             _CLOSED_OTHERS.format(connections=len(controller_connections(markers))).rstrip("\n"),
             "",
             "## The FMUs" + _TAIL.format(markers=markers).rsplit("\n## The FMUs", 1)[1]]
    for model in MODEL_NAMES:
        lines += _fmu_section(model, fmu_paths[model], markers)
    lines += _fmu_section(CONTROLLER_MODEL, controller, markers)
    return "\n".join(lines).rstrip() + "\n"


def write_export_docs(path: Path | None = None,
                      fmu_paths: Mapping[str, Path] | None = None) -> Path:
    """Write ``docs/export.md`` (or ``path``) from the FMUs' model descriptions."""
    from cosim.files.results import write_atomic

    path = Path(path or DOCS_PATH)
    write_atomic(path, render_export_docs(fmu_paths).encode())
    return path
