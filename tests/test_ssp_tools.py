"""The export in independent SSP and FMI tools, run with the very lines docs/export.md shows.

Oracle: our own master (Jacobi scheme, the same FMUs, the scenario's parameters) driven with the
same mirror commands as each snippet of ``cosim.interop.export_snippets``, which the tests run
verbatim on a 0.5 s export of paper-static-helix. The tools step Jacobi-style and call the same FMU
binaries with the same inputs; what differs is the last bit of the communication point they pass
to doStep (ecos and FMPy sum the steps, libcosim converts integer nanoseconds, our master takes
t0 + k h), which the mirror's slew limit sees. So: Booleans equal, Reals to RTOL = 1e-12
relative (measured: at most 4e-14, a few ulps amplified by the camera projection).
FMPy's SSP runner starts every connector at 0 and applies its inputs one step late: fed that
effective command sequence, our master agrees with it from the cameras' first frame after
initialization on (before it FMPy's cameras show the frame taken from their start inputs). FMPy's
``simulate_fmu`` sets the inputs during initialization too, so the mirror in the
fmu-manipulation-toolbox container starts at rest at command(0): our master does the same for
that comparison. Every comparison also checks that the left and right spots differ as in our
run, so the parameter sets were applied.
"""

from __future__ import annotations

import logging
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.interop import export_snippets as snippets
from cosim.interop.export import MIRROR_INPUTS, export_scenario
from cosim.run.master import CoSimulation
from cosim.run.plant import open_plant, plant_connections
from cosim.run.scenario import load_scenario
from cosim.run.scene import build_scene

SCENARIO, STOP, STEP = "paper-static-helix", 0.5, 0.005
STEPS = round(STOP / STEP)
FRAME_STEPS = round(1 / 25.0 / STEP)         # steps per camera frame (25 frames/s)
FIRST_FRAME = FRAME_STEPS - 1                # the step after which the cameras take frame 1
COLUMNS = [*snippets.REALS, *snippets.FLAGS]
REALS = slice(1, 1 + len(snippets.REALS))    # columns of a row: time, *REALS, *FLAGS
FLAGS = slice(REALS.stop, None)
ANGLES = slice(5, 7)
RTOL = 1e-12


def short_scenario():
    return load_scenario(SCENARIO, {"scenario.duration": STOP})


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory, fmu_dir: Path):
    return export_scenario(short_scenario(), tmp_path_factory.mktemp("tools") / "out",
                           fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def baked(tmp_path_factory: pytest.TempPathFactory, fmu_dir: Path):
    return export_scenario(short_scenario(), tmp_path_factory.mktemp("tools") / "baked",
                           bake_parameters=True, fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def parameters(fmu_paths: dict) -> dict:
    return build_scene(short_scenario(), fmu_paths).parameters


def run_snippet(kind: str, folder: Path, baked_folder: Path | None = None) -> dict:
    """Run the documented snippet ``kind`` (after ``command``) and return its namespace."""
    code = snippets.COMMANDS.template + snippets.render(
        snippets.SNIPPETS[kind], folder=str(folder), scenario=SCENARIO, stop=STOP, step=STEP,
        baked=str(baked_folder or "BAKED"))
    namespace: dict = {"__name__": f"snippet_{kind}"}
    exec(compile(code, f"<docs/export.md: {kind}>", "exec"), namespace)  # noqa: S102
    return namespace


def commands(command, shift: bool = False) -> np.ndarray:
    """(STEPS, 4) mirror inputs per step, as ``command(t)`` gives them; with ``shift``, as
    FMPy's runner applies them (zeros first, then each one step late)."""
    rows = np.array([[command(k * STEP)[n] for n in MIRROR_INPUTS] for k in range(STEPS)])
    return np.vstack([np.zeros((1, 4)), rows[:-1]]) if shift else rows


def run_ours(fmu_paths: dict, parameters: dict, inputs: np.ndarray,
             initial: np.ndarray | None = None) -> np.ndarray:
    """Our Jacobi master: ``[time, *REALS, *FLAGS]`` after each step; ``initial``: the mirror
    inputs set during initialization (the mirror starts at rest at its target)."""
    blocks = open_plant(fmu_paths, parameters)
    master = CoSimulation(blocks, plant_connections(64), STEP, scheme="jacobi")
    try:
        master.initialize(inputs=None if initial is None else
                          {"mirror": dict(zip(MIRROR_INPUTS, map(float, initial), strict=True))})
        by_name = {b.instance_name: b for b in blocks}
        drive = by_name["mirror"].writer(list(MIRROR_INPUTS))
        readers = [by_name[b].reader([v]) for b, v in COLUMNS]
        rows = []
        for values in inputs:
            drive(values)
            rows.append([master.step(), *(read()[0] for read in readers)])
    finally:
        master.close()
    return np.array(rows, dtype=float)


def assert_agree(theirs: np.ndarray, ours: np.ndarray) -> None:
    """Rows ``[time, *REALS, *FLAGS]``: times and Reals to rounding, Booleans exactly."""
    np.testing.assert_allclose(theirs[:, 0], ours[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(theirs[:, REALS], ours[:, REALS], rtol=RTOL, atol=1e-15)
    np.testing.assert_array_equal(theirs[:, FLAGS], ours[:, FLAGS])


def check_scene(rows: np.ndarray) -> None:
    """The run is a real test: the spots move and are seen, left and right differ."""
    left_u, right_u = rows[:, 1], rows[:, 3]
    assert np.ptp(left_u) > 20.0 and rows[:, 7].all() and rows[:, 8].all()
    assert np.mean(np.abs(left_u - right_u)) > 5.0  # the camera parameters were applied


# ------------------------------------------------------------------------------ engines

def test_ecos_runs_the_components_ssp_like_our_master(exported, fmu_paths: dict,
                                                      parameters: dict) -> None:
    try:
        import ecospy  # noqa: F401
    except OSError as error:  # libecosc.so is there, a library it links is not
        pytest.skip(f"ecospy cannot load its library: {error} (.ci/run installs libtbb12)")
    namespace = run_snippet("ecos", exported.folder)
    theirs = np.array(namespace["rows"], dtype=float)
    ours = run_ours(fmu_paths, parameters, commands(namespace["command"]))
    check_scene(ours)
    assert_agree(theirs, ours)


def test_libcosim_runs_the_components_ssp_like_our_master(exported, fmu_paths: dict,
                                                          parameters: dict) -> None:
    pytest.importorskip("libcosimpy")
    namespace = run_snippet("libcosim", exported.folder)
    theirs = np.array(namespace["rows"], dtype=float)
    ours = run_ours(fmu_paths, parameters, commands(namespace["command"]))
    check_scene(ours)
    assert_agree(theirs, ours)


def test_container_of_the_baked_ssp_runs_like_our_master(baked, fmu_paths: dict,
                                                         parameters: dict) -> None:
    pytest.importorskip("fmu_manipulation_toolbox")
    namespace = run_snippet("container", baked.folder, baked.folder)
    result = namespace["result"]
    inputs = commands(namespace["command"])
    ours = run_ours(fmu_paths, parameters, inputs, initial=inputs[0])  # as simulate_fmu does
    check_scene(ours)
    assert len(result) == STEPS + 1  # row 0: after initialization
    theirs = np.column_stack([result["time"][1:],
                              *(result[f"{i}_{v}"][1:].astype(float) for i, v in COLUMNS)])
    assert_agree(theirs, ours)


# ---------------------------------------------------------------------- FMPy's runner

def test_fmpy_runs_the_ssp_through_its_interface(exported, fmu_paths: dict,
                                                 parameters: dict) -> None:
    namespace = run_snippet("fmpy", exported.folder)
    result = namespace["result"]
    assert len(result) == STEPS
    theirs = np.column_stack([result["time"] + STEP,
                              *(result[f"{i}_{v}"].astype(float) for i, v in COLUMNS)])
    ours = run_ours(fmu_paths, parameters, commands(namespace["command"], shift=True))
    check_scene(ours[FIRST_FRAME:])
    assert_agree(theirs[FIRST_FRAME:], ours[FIRST_FRAME:])
    np.testing.assert_allclose(theirs[:, ANGLES], ours[:, ANGLES], rtol=RTOL, atol=1e-15)
    # before the first new frame FMPy's cameras show the frame of their start inputs
    assert not np.array_equal(theirs[:FIRST_FRAME, 1], ours[:FIRST_FRAME, 1])


def test_engines_refuse_connections_to_the_system(exported) -> None:
    """Why there are two archives: libcosim and ecos take component-to-component connections
    only (if this fails, a new version accepts the system's connectors: one archive will do)."""
    pytest.importorskip("libcosimpy")
    from libcosimpy._internal import get_last_error_message
    from libcosimpy.CosimExecution import CosimExecution

    with pytest.raises(AssertionError):
        CosimExecution.from_ssp_file(str(exported.ssp))
    assert get_last_error_message() == "No such node (<xmlattr>.startElement)"
    try:
        from ecospy import EcosSimulation
    except OSError as error:
        pytest.skip(f"ecospy cannot load its library: {error}")
    with pytest.raises(Exception, match="^No element named: $"):
        EcosSimulation(ssp_path=str(exported.ssp), step_size=STEP)


# ------------------------------------------------------------------ standards, checker

def test_both_archives_are_valid_ssp(exported, tmp_path: Path) -> None:
    from pyssp_standard.ssd import SSD
    from pyssp_standard.ssv import SSV

    for archive in (exported.ssp, exported.components_ssp):
        folder = tmp_path / archive.name
        with zipfile.ZipFile(archive) as zf:
            zf.extractall(folder)
        documents = [SSD(folder / "SystemStructure.ssd")]
        documents += [SSV(path) for path in sorted((folder / "resources").glob("*.ssv"))]
        assert len(documents) == 5
        for document in documents:  # raises XMLSchemaValidationError naming the element
            document.check_compliance(document.schemas[document.identifier],
                                      document.namespaces)


def test_a_broken_ssd_fails_the_schema_check(exported, tmp_path: Path) -> None:
    """The check above can fail: a connector of an unknown kind is refused."""
    import xmlschema
    from pyssp_standard.ssd import SSD

    with zipfile.ZipFile(exported.ssp) as zf:
        text = zf.read("SystemStructure.ssd").decode()
    path = tmp_path / "SystemStructure.ssd"
    path.write_text(text.replace('kind="input"', 'kind="sideways"', 1))
    document = SSD(path)
    with pytest.raises(xmlschema.XMLSchemaValidationError, match="sideways"):
        document.check_compliance(document.schemas[document.identifier], document.namespaces)


def test_fmus_pass_the_fmu_manipulation_toolbox_checker(exported, baked,
                                                        caplog: pytest.LogCaptureFixture) -> None:
    from fmu_manipulation_toolbox.checker import OperationGenericCheck, OperationSemanticCheck
    from fmu_manipulation_toolbox.operations import FMU

    paths = {*exported.fmus.values(), *baked.fmus.values()}
    assert len(paths) == 7  # 3 plain, 4 baked
    for path in sorted(paths):
        generic, semantic = OperationGenericCheck(), OperationSemanticCheck()
        with caplog.at_level(logging.ERROR, logger="fmu_manipulation_toolbox"), FMU(
                str(path)) as fmu:
            fmu.apply_operation(generic)
            fmu.apply_operation(semantic)
        assert generic.compliant_with_version == "2.0", path.name
        assert semantic.errors == [], path.name
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


def test_parameter_sets_share_the_scenario_name(exported) -> None:
    """ecos applies sets by name, one name per init: every component's set is the scenario's."""
    with zipfile.ZipFile(exported.components_ssp) as zf:
        names = {n: zf.read(n).decode() for n in zf.namelist() if n.endswith(".ssv")}
    assert len(names) == 4
    for text in names.values():
        assert f'version="1.0" name="{SCENARIO}">' in text


def test_snippets_leave_no_trace_logging(exported, capfd: pytest.CaptureFixture) -> None:
    """libcosim logs every FMU call at trace level unless its level is set: the snippet sets it."""
    pytest.importorskip("libcosimpy")
    run_snippet("libcosim", exported.folder)
    out, err = capfd.readouterr()
    lines = [line for line in (out + err).splitlines() if line.strip()]
    assert len(lines) <= 3, lines[:10]
    assert math.isclose(float(lines[-1].strip("[]").split(",")[0]), STOP)
