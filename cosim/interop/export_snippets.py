"""The lines that run an export in other tools, as shown in ``docs/export.md``.

Each snippet is a ``string.Template`` over ``$dir`` (the export folder), ``$baked`` (a
``--bake-parameters`` export), ``$scenario``, ``$stop`` and ``$step``. The docs render them with
the placeholders a reader replaces (``DIR``, the scenario's real stop time and step); the tests
(``tests/test_ssp_tools.py``) run the very same text on a real export and compare the outputs
with our own master, so the docs cannot drift from what works.

Every plant snippet drives the mirror with ``command(t)`` from ``COMMANDS`` and leaves its
outputs in ``rows`` (ecos, libcosim: ``[time, *REALS, *FLAGS]`` after each step) or ``result``
(FMPy: a structured array with a column per connector). The closed-loop snippets
(``CLOSED_SNIPPETS``, a ``--closed-loop`` export) drive nothing: they run the system and leave
``rows`` (``[time, *CLOSED_REALS, finished, frame_count]`` after each step) or ``result``.
"""

from __future__ import annotations

from string import Template

__all__ = ["CLOSED_ECOS", "CLOSED_FMPY", "CLOSED_LIBCOSIM", "CLOSED_REALS", "CLOSED_SNIPPETS",
           "COMMANDS", "CONTAINER", "ECOS", "FLAGS", "FMPY_SSP", "LIBCOSIM", "REALS", "SNIPPETS"]

# what the snippets read, as (instance, variable); the SSP's system outputs are port names
REALS = (("left", "spot_u"), ("left", "spot_v"), ("right", "spot_u"), ("right", "spot_v"),
         ("mirror", "angle_a"), ("mirror", "angle_b"))
FLAGS = (("left", "spot_visible"), ("right", "spot_visible"), ("mirror", "saturated"))

COMMANDS = Template('''\
import math


def command(t):
    """The mirror commands at time t (s): tilt set-points (rad) and slew limits (rad/s)."""
    return {"target_a": 0.01 * math.sin(2 * math.pi * t),
            "target_b": 0.022 + 0.01 * math.sin(4 * math.pi * t),
            "velocity_a": 0.5, "velocity_b": 0.5}
''')

FMPY_SSP = Template('''\
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

ssp = "$dir/$scenario.ssp"
# FMPy's runner applies no parameter binding of the SSD, only `parameter_set`, whose names
# are <component>.<variable> (and whose Booleans must be Python booleans): build it from them
parameters = ParameterSet(parameters=[
    Parameter(name=f"{c.name}.{p.name}", type=p.type,
              value=p.value in ("true", "1") if p.type == "Boolean" else p.value)
    for c in read_ssd(ssp).system.elements for b in c.parameterBindings
    for s in b.parameterValues for p in s.parameters])
result = simulate_ssp(ssp, stop_time=$stop, step_size=$step, parameter_set=parameters,
                      input={f"mirror_{n}": (lambda t, n=n: command(t)[n]) for n in command(0)})
# one row per step, taken after it: row k holds the outputs at time[k] + step_size
print(result["time"][-1], result["left_spot_u"][-1], result["right_spot_u"][-1],
      result["left_spot_visible"][-1], result["mirror_angle_a"][-1])
''')

CONTAINER = Template('''\
import logging
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu
from fmu_manipulation_toolbox.assembly import Assembly

logging.getLogger("fmu_manipulation_toolbox").setLevel(logging.ERROR)  # a warning per unread output
# the container takes the SSD's connections and system connectors, not its parameter sets:
# build it from a --bake-parameters export, whose FMUs start at the scenario's values
Assembly("$scenario.ssp", fmu_directory=Path("$baked"), default_step_size=$step).make_fmu()
names = [f"mirror_{n}" for n in command(0)]
signals = np.array([(t, *command(t).values()) for t in np.arange(0, $stop, $step)],
                   dtype=[("time", float)] + [(n, float) for n in names])
outputs = ["left_spot_u", "left_spot_v", "right_spot_u", "right_spot_v", "mirror_angle_a",
           "mirror_angle_b", "left_spot_visible", "right_spot_visible", "mirror_saturated"]
result = simulate_fmu("$baked/$scenario.fmu", stop_time=$stop, output_interval=$step,
                      input=signals, output=outputs)
# row k: the outputs at time[k] (row 0 after initialization)
print(result["time"][-1], result["left_spot_u"][-1], result["right_spot_u"][-1])
''')

ECOS = Template('''\
from ecospy import EcosLib, EcosSimulation

EcosLib.set_log_level("warn")
reals = ["left::spot_u", "left::spot_v", "right::spot_u", "right::spot_v",
         "mirror::angle_a", "mirror::angle_b"]
flags = ["left::spot_visible", "right::spot_visible", "mirror::saturated"]
rows = []
with EcosSimulation(ssp_path="$dir/$scenario.components.ssp", step_size=$step) as sim:
    sim.init(parameter_set="$scenario")  # ecos applies a parameter set only when named
    for k in range(round($stop / $step)):
        for name, value in command(k * $step).items():
            sim.set_real(f"mirror::{name}", value)
        sim.step()
        rows.append([sim.get_time(), *(sim.get_real(v) for v in reals),
                     *(sim.get_bool(v) for v in flags)])
    sim.terminate()
print(rows[-1])
''')

LIBCOSIM = Template('''\
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimManipulator import CosimManipulator
from libcosimpy.CosimObserver import CosimObserver

log_output_level(CosimLogLevel.WARNING)  # else every FMU call is logged (trace level)
execution = CosimExecution.from_ssp_file("$dir/$scenario.components.ssp")  # step: the SSD's
# or: CosimExecution.from_osp_config_file("$dir/OspSystemStructure.xml")
index = {n: execution.slave_index_from_instance_name(n) for n in ("mirror", "left", "right")}
refs = {n: {v.name.decode(): v.reference for v in execution.slave_variables(i)}
        for n, i in index.items()}
drive = CosimManipulator.create_override()
execution.add_manipulator(drive)
observer = CosimObserver.create_last_value()
execution.add_observer(observer)
reals = [("left", "spot_u"), ("left", "spot_v"), ("right", "spot_u"), ("right", "spot_v"),
         ("mirror", "angle_a"), ("mirror", "angle_b")]
flags = [("left", "spot_visible"), ("right", "spot_visible"), ("mirror", "saturated")]
rows = []
for k in range(round($stop / $step)):
    values = command(k * $step)
    drive.slave_real_values(index["mirror"], [refs["mirror"][n] for n in values],
                            list(values.values()))
    execution.step()
    rows.append([execution.status().current_time * 1e-9,
                 *(observer.last_real_values(index[c], [refs[c][v]])[0] for c, v in reals),
                 *(observer.last_boolean_values(index[c], [refs[c][v]])[0] for c, v in flags)])
print(rows[-1])
''')

SNIPPETS = {"fmpy": FMPY_SSP, "container": CONTAINER, "ecos": ECOS, "libcosim": LIBCOSIM}

# ---- the closed loop (lasersteer export <scenario> --closed-loop): nothing to drive

# what the closed-loop snippets read, as (instance, variable), then finished and frame_count
CLOSED_REALS = (("mirror", "angle_a"), ("mirror", "angle_b"), ("left", "spot_u"),
                ("left", "spot_v"), ("right", "spot_u"), ("right", "spot_v"),
                ("controller", "target_a"), ("controller", "target_b"))

CLOSED_FMPY = Template('''\
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

ssp = "$dir/$scenario.ssp"
# FMPy's runner applies no parameter binding of the SSD, only `parameter_set`: build it
parameters = ParameterSet(parameters=[
    Parameter(name=f"{c.name}.{p.name}", type=p.type,
              value=p.value in ("true", "1") if p.type == "Boolean" else p.value)
    for c in read_ssd(ssp).system.elements for b in c.parameterBindings
    for s in b.parameterValues for p in s.parameters])
result = simulate_ssp(ssp, stop_time=$stop, step_size=$step, parameter_set=parameters)
# one row per step, taken after it: row k holds the outputs at time[k] + step_size
done = result["controller_finished"]
print(result["time"][-1], result["controller_frame_count"][-1], done.any(),
      result["mirror_angle_a"][-1], result["left_spot_u"][-1])
''')

CLOSED_ECOS = Template('''\
from ecospy import EcosLib, EcosSimulation

EcosLib.set_log_level("warn")
reals = ["mirror::angle_a", "mirror::angle_b", "left::spot_u", "left::spot_v", "right::spot_u",
         "right::spot_v", "controller::target_a", "controller::target_b"]
rows = []
with EcosSimulation(ssp_path="$dir/$scenario.components.ssp", step_size=$step) as sim:
    sim.init(parameter_set="$scenario")  # ecos applies a parameter set only when named
    for k in range(round($stop / $step)):
        sim.step()
        rows.append([sim.get_time(), *(sim.get_real(v) for v in reals),
                     sim.get_bool("controller::finished"),
                     sim.get_integer("controller::frame_count")])
    sim.terminate()
print(rows[-1])
''')

CLOSED_LIBCOSIM = Template('''\
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

log_output_level(CosimLogLevel.WARNING)  # else every FMU call is logged (trace level)
execution = CosimExecution.from_ssp_file("$dir/$scenario.components.ssp")  # step: the SSD's
# or: CosimExecution.from_osp_config_file("$dir/OspSystemStructure.xml")
index = {n: execution.slave_index_from_instance_name(n)
         for n in ("mirror", "left", "right", "controller")}
refs = {n: {v.name.decode(): v.reference for v in execution.slave_variables(i)}
        for n, i in index.items()}
observer = CosimObserver.create_last_value()
execution.add_observer(observer)
reals = [("mirror", "angle_a"), ("mirror", "angle_b"), ("left", "spot_u"), ("left", "spot_v"),
         ("right", "spot_u"), ("right", "spot_v"), ("controller", "target_a"),
         ("controller", "target_b")]
controller = index["controller"]
rows = []
for k in range(round($stop / $step)):
    execution.step()
    rows.append([execution.status().current_time * 1e-9,
                 *(observer.last_real_values(index[c], [refs[c][v]])[0] for c, v in reals),
                 observer.last_boolean_values(controller, [refs["controller"]["finished"]])[0],
                 observer.last_integer_values(controller, [refs["controller"]["frame_count"]])[0]])
print(rows[-1])
''')

CLOSED_SNIPPETS = {"fmpy": CLOSED_FMPY, "ecos": CLOSED_ECOS, "libcosim": CLOSED_LIBCOSIM}


def render(snippet: Template, *, folder: str, scenario: str, stop: float, step: float,
           baked: str = "BAKED") -> str:
    """``snippet`` with its placeholders filled in."""
    return snippet.substitute(dir=folder, baked=baked, scenario=scenario, stop=repr(stop),
                              step=repr(step))
