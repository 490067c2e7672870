"""The plant chain (mirror -> target -> two cameras) in OSP libcosim, the independent importer
the tests and benchmarks compare our master against. Needs ``libcosimpy`` (a test extra)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from cosim.run.plant import MODEL_OF, PLANT_ORDER, plant_connections

__all__ = ["LibcosimPlant", "libcosim_plant"]

CASTS = {"Real": float, "Integer": int, "Boolean": bool}


@dataclass
class LibcosimPlant:
    """A libcosim execution of the plant: slave indices and (value reference, type) by name."""

    execution: object
    index: dict[str, int]
    refs: dict[str, dict[str, tuple[int, str]]]


def libcosim_plant(fmu_paths: Mapping[str, Path], parameters: Mapping[str, Mapping],
                   step_ns: int, marker_count: int = 64) -> LibcosimPlant:
    """Load the four plant FMUs in libcosim with ``parameters`` as initial values, wired as
    ``plant_connections``; libcosim's own logging is turned down to warnings."""
    from fmpy import read_model_description
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)  # libcosim turns on every FMU log category
    execution = CosimExecution.from_step_size(step_ns)
    setters = {"Real": execution.real_initial_value, "Integer": execution.integer_initial_value,
               "Boolean": execution.boolean_initial_value}
    index, refs = {}, {}
    for name in PLANT_ORDER:
        path = fmu_paths[MODEL_OF[name]]
        index[name] = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path),
                                                                instance_name=name))
        refs[name] = {v.name: (v.valueReference, v.type)
                      for v in read_model_description(str(path)).modelVariables}
        for var, value in parameters.get(name, {}).items():
            vr, kind = refs[name][var]
            setters[kind](index[name], vr, CASTS[kind](value))
    for connection in plant_connections(marker_count):
        src, src_var, dst, dst_var = connection.split()
        (out_vr, kind), (in_vr, _) = refs[src][src_var], refs[dst][dst_var]
        connect = (execution.connect_boolean_variables if kind == "Boolean"
                   else execution.connect_real_variables)
        connect(index[src], out_vr, index[dst], in_vr)
    return LibcosimPlant(execution, index, refs)
