"""Frequency-response checks of the mirror: measure by a sine sweep, fit a low-order model,
compare with the MirrorS334 FMU's transfer function, and the margins of the visual loop.

The measurement is the ratio of the measured tilt to the commanded one at each frequency, from a
least-squares sine fit over whole periods after the transient. The reference model is the FMU's
own servo, ``wn^2 / (s^2 + 2 zeta wn s + wn^2)`` times its transport delay, built in
python-control from the same parameters.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import control
import numpy as np
from scipy.optimize import least_squares

from fmu.loading import FmuBlock
from hardware_bridge.address import Address, parse_address
from hardware_bridge.errors import DeviceError
from lasersteer.errors import LasersteerError

if TYPE_CHECKING:
    from hardware_bridge.session import DeviceSession

__all__ = ["FittedModel", "FreqrespError", "FrequencyResponse", "compare", "fit_second_order",
           "frequency_summary", "measure_device", "measure_fmu", "measure_on_controller",
           "model_transfer_function", "response_errors", "sine_response", "visual_loop_margins"]

DEFAULT_FREQUENCIES = tuple(float(f) for f in np.geomspace(20.0, 3000.0, 16))


class FreqrespError(LasersteerError, ValueError):
    """A frequency-response sweep that cannot be run as asked (e.g. it would leave the
    travel)."""


@dataclass(frozen=True)
class FrequencyResponse:
    """Measured (or modelled) response at ``frequencies`` (Hz): output / command, complex."""

    frequencies: np.ndarray
    response: np.ndarray

    @property
    def gain_db(self) -> np.ndarray:
        return 20 * np.log10(np.abs(self.response))

    @property
    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.unwrap(np.angle(self.response)))


@dataclass(frozen=True)
class FittedModel:
    """A second-order low-pass with a transport delay, fitted to a measured response."""

    natural_frequency_hz: float
    damping: float
    delay_s: float

    def transfer_function(self) -> control.TransferFunction:
        wn = 2 * math.pi * self.natural_frequency_hz
        return control.tf([wn**2], [1.0, 2 * self.damping * wn, wn**2])

    def evaluate(self, frequencies: np.ndarray) -> np.ndarray:
        s = 2j * math.pi * np.asarray(frequencies)
        return self.transfer_function()(s) * np.exp(-s * self.delay_s)


def phasor(times: np.ndarray, signal: np.ndarray, frequency: float) -> complex:
    """Complex amplitude a of ``signal ~ Im(a e^{i w t}) + c`` by least squares."""
    w = 2 * math.pi * frequency
    basis = np.column_stack([np.sin(w * times), np.cos(w * times), np.ones_like(times)])
    (s, c, _), *_ = np.linalg.lstsq(basis, signal, rcond=None)
    return complex(s, c)


def sine_response(times: np.ndarray, command: np.ndarray, output: np.ndarray,
                  frequency: float, output_times: np.ndarray | None = None) -> complex:
    """Complex ratio output / command at ``frequency`` (Hz), each fitted at its own times."""
    out_t = times if output_times is None else output_times
    return phasor(out_t, output, frequency) / phasor(times, command, frequency)


def measure_fmu(fmu_path: Path, parameters: Mapping[str, float | bool] | None = None,
                frequencies: tuple[float, ...] = DEFAULT_FREQUENCIES, amplitude: float = 1e-3,
                step_size: float = 5e-6, settle_periods: int = 3,
                fit_periods: int = 3) -> FrequencyResponse:
    """Sine sweep of axis A of the MirrorS334 FMU, stepped directly (no device in between).

    ``amplitude`` in rad; the FMU is stepped at ``step_size`` (s), the command held over each
    step (its zero-order hold is part of what is measured, as on a real controller).
    """
    params = {"resolution": 0.0, **dict(parameters or {})}
    response = []
    for frequency in frequencies:
        with FmuBlock(fmu_path, "freqresp", params) as block:
            block.initialize()
            write, read = block.writer(["target_a"]), block.reader(["angle_a"])
            periods = settle_periods + fit_periods
            n = max(int(round(periods / (frequency * step_size))), 50)
            h = periods / frequency / n
            t = h * np.arange(n)
            command = amplitude * np.sin(2 * math.pi * frequency * t)
            output = np.empty(n)
            for k in range(n):
                write([command[k]])
                block.do_step(t[k], h)
                output[k] = read()[0]
        keep = t >= settle_periods / frequency
        # the command sampled at t_k holds over [t_k, t_k + h), the output is read at t_k + h;
        # undo the hold's own delay of h/2 so that the servo alone is measured
        ratio = sine_response(t[keep], command[keep], output[keep], frequency, t[keep] + h)
        response.append(ratio * np.exp(1j * math.pi * frequency * h)
                        / np.sinc(frequency * h))
    return FrequencyResponse(np.array(frequencies, float), np.array(response))


def model_transfer_function(parameters: Mapping[str, float]) -> FittedModel:
    """The FMU's servo model from its parameters (defaults as in its model description)."""
    return FittedModel(float(parameters.get("natural_frequency", 1000.0)),
                       float(parameters.get("damping", 1 / math.sqrt(2))),
                       float(parameters.get("delay", 0.0)))


def fit_second_order(measured: FrequencyResponse,
                     initial: FittedModel | None = None) -> FittedModel:
    """Least-squares fit of (natural frequency, damping, delay) to a measured response."""
    initial = initial or FittedModel(float(np.median(measured.frequencies)), 0.7, 0.0)

    def residual(x: np.ndarray) -> np.ndarray:
        model = FittedModel(math.exp(x[0]), x[1], x[2] * 1e-6).evaluate(measured.frequencies)
        error = np.log(model / measured.response)  # log gain and phase errors alike
        return np.concatenate([error.real, error.imag])

    x0 = [math.log(initial.natural_frequency_hz), initial.damping, initial.delay_s * 1e6]
    fit = least_squares(residual, x0, bounds=([-10, 0.01, 0.0], [15, 10.0, 1e5]))
    return FittedModel(math.exp(fit.x[0]), float(fit.x[1]), float(fit.x[2]) * 1e-6)


def bandwidth_hz(model: FittedModel) -> float:
    """-3 dB bandwidth of a model, delay ignored (it changes the phase only)."""
    return float(control.bandwidth(model.transfer_function())) / (2 * math.pi)


def measured_bandwidth_hz(measured: FrequencyResponse) -> float:
    """The first -3 dB crossing of the measured gain, interpolated in log frequency."""
    gain = measured.gain_db
    below = np.flatnonzero(gain < -3.0103)
    if below.size == 0 or below[0] == 0:
        return float("nan")
    k = below[0]
    f0, f1 = np.log(measured.frequencies[k - 1]), np.log(measured.frequencies[k])
    g0, g1 = gain[k - 1], gain[k]
    return float(np.exp(f0 + (-3.0103 - g0) * (f1 - f0) / (g1 - g0)))


def response_errors(measured: FrequencyResponse, model: FittedModel) -> dict[str, np.ndarray]:
    """Per measured frequency: ``gain_error_db`` (dB) and ``phase_error_deg`` (deg) of the
    measurement against ``model``."""
    ratio = measured.response / model.evaluate(measured.frequencies)
    return {"gain_error_db": 20 * np.log10(np.abs(ratio)),
            "phase_error_deg": np.degrees(np.angle(ratio))}


def compare(measured: FrequencyResponse, model: FittedModel) -> dict:
    """Per-frequency gain (dB) and phase (deg) errors of the measurement against a model, the
    bandwidths and the resonance."""
    errors = response_errors(measured, model)
    fitted = fit_second_order(measured, model)
    peak = int(np.argmax(np.abs(measured.response)))
    return {
        "frequency_hz": measured.frequencies.tolist(),
        "gain_error_db": errors["gain_error_db"].tolist(),
        "phase_error_deg": errors["phase_error_deg"].tolist(),
        "bandwidth_hz": measured_bandwidth_hz(measured),
        "fitted_bandwidth_hz": bandwidth_hz(fitted),
        "model_bandwidth_hz": bandwidth_hz(model),
        "fitted_model": {"natural_frequency_hz": fitted.natural_frequency_hz,
                         "damping": fitted.damping, "delay_s": fitted.delay_s},
        "reference_model": {"natural_frequency_hz": model.natural_frequency_hz,
                            "damping": model.damping, "delay_s": model.delay_s},
        "resonance": {"frequency_hz": float(measured.frequencies[peak]),
                      "peak_gain_db": float(measured.gain_db[peak])},
    }


def visual_loop_margins(mirror: FittedModel, frame_rate: float = 25.0,
                        loop_bandwidth: float = 15.8, latency_frames: int = 1) -> dict:
    """Stability margins of the visual loop at the camera rate with this mirror.

    The loop: the controller integrates a rate command once per frame (the MOV q + q_dot T
    command) with a proportional visual correction of bandwidth ``loop_bandwidth`` (rad/s; the
    path-following law's lateral dynamics, v0 sqrt(alpha1) = 15.8 rad/s for 25 mm/s and
    alpha1 = 0.4 /mm^2), the mirror discretized with a zero-order hold at the frame period, and
    ``latency_frames`` of image latency. Returns gain margin (dB), phase margin (deg) and the
    crossover frequency (Hz).
    """
    period = 1.0 / frame_rate
    mirror_tf = mirror.transfer_function()
    if mirror.delay_s > 0:
        mirror_tf = mirror_tf * control.tf(*control.pade(mirror.delay_s, 3))
    # the rate command, held over a frame, ramps the set-point (1/s) through the mirror;
    # a mirror much faster than the frame rate leaves poles and zeros at ~0: cancel them
    plant = control.minreal(control.c2d(mirror_tf * control.tf([1.0], [1.0, 0.0]), period,
                                        method="zoh"), tol=1e-9, verbose=False)
    loop = loop_bandwidth * plant
    for _ in range(latency_frames):
        loop = loop * control.TransferFunction([1.0], [1.0, 0.0], period)
    gm, pm, _, wg, wc, _ = control.stability_margins(loop)
    return {"gain_margin_db": float(20 * np.log10(gm)) if np.isfinite(gm) else float("inf"),
            "phase_margin_deg": float(pm), "crossover_hz": float(wc) / (2 * math.pi),
            "phase_crossover_hz": float(wg) / (2 * math.pi), "frame_rate_hz": frame_rate,
            "loop_bandwidth_rad_s": loop_bandwidth, "latency_frames": latency_frames}


SERVO_UPDATE_TIME = 0x0E000200  # E-727 parameter id of the servo cycle (s)


def measure_device(session: DeviceSession, axis: str, frequencies: tuple[float, ...],
                   amplitude: float, settle_periods: int = 3, fit_periods: int = 3,
                   timeout: float = 30.0) -> FrequencyResponse:
    """Sine sweep of one axis of a PI controller through its wave generator and data recorder.

    Parameters
    ----------
    session : DeviceSession
        A started session (servo on) with ``axis`` among its axes; every exchange goes through
        its ``call``.
    axis : str
        The controller axis to sweep.
    frequencies : tuple of float
        Hz; each is rounded to a whole number of servo cycles per period.
    amplitude : float
        Peak to peak, device units, around the axis' current position (which must leave it
        inside TMN?/TMX?).
    settle_periods, fit_periods : int
        Periods left to settle, and fitted, per frequency.
    timeout : float
        s per frequency for the wave output and the recorder readout.

    Per frequency: a SIN_P wave table of one period, ``settle + fit`` cycles, the commanded
    (option 1) and actual (option 2) positions recorded every servo cycle from the wave
    generator's start, then the actual/commanded ratio fitted over the last periods.

    Raises
    ------
    FreqrespError
        The sweep would leave the travel.
    BridgeError
        The controller failed or went silent (``LinkLost``, ``DeviceError``).
    """
    device = session.device
    servo = float(session.call("SPA?", device.qSPA, axis, SERVO_UPDATE_TIME)[axis][
        SERVO_UPDATE_TIME])
    centre = float(session.call("POS?", device.qPOS, axis)[axis])
    _check_sweep_travel(session, axis, centre, amplitude)
    measured_f, response = [], []
    for frequency in frequencies:
        points = max(int(round(1.0 / (frequency * servo))), 4)
        n = points * (settle_periods + fit_periods)
        commanded, actual = _record_sine(session, axis, points, n, centre, amplitude, servo,
                                         timeout)
        t = servo * np.arange(n)
        keep = t >= settle_periods * points * servo
        f_actual = 1.0 / (points * servo)
        measured_f.append(f_actual)
        response.append(sine_response(t[keep], commanded[keep], actual[keep], f_actual))
        session.call("MOV", device.MOV, axis, centre)
    return FrequencyResponse(np.array(measured_f), np.array(response))


def _check_sweep_travel(session: DeviceSession, axis: str, centre: float,
                        amplitude: float) -> None:
    low, high = session.travel()[axis]
    if not (amplitude > 0 and low <= centre - amplitude / 2 and centre + amplitude / 2 <= high):
        raise FreqrespError(f"freqresp amplitude {amplitude:g} (peak to peak, device units) "
                            f"around axis {axis} at {centre:g} must stay inside its travel "
                            f"[{low:g}, {high:g}]")


def _record_sine(session: DeviceSession, axis: str, points: int, n: int, centre: float,
                 amplitude: float, servo: float, timeout: float) -> tuple[np.ndarray, ...]:
    """Output ``n`` samples of a one-period SIN_P wave and read the commanded and actual
    positions back (device units)."""
    device = session.device
    session.call("WAV", device.WAV_SIN_P, table=1, firstpoint=1, numpoints=points, append="X",
                 center=points // 2, amplitude=amplitude, offset=centre - amplitude / 2,
                 seglength=points)
    session.call("wave generator set-up", _set_up_recording, device, axis,
                 n // points)
    deadline = time.monotonic() + timeout
    time.sleep(n * servo)
    while session.call("WGO?", device.qWGO, 1)[1]:
        if time.monotonic() > deadline:
            raise DeviceError(f"the wave generator still runs after {timeout:g} s")
        time.sleep(0.01)
    session.call("DRR?", device.qDRR, [1, 2], 1, n)
    while session.call("DRR? readout", lambda: device.bufstate) is not True:
        if time.monotonic() > deadline:
            raise DeviceError(f"data recorder: {n} samples not read within {timeout:g} s")
        time.sleep(0.01)
    return tuple(np.asarray(column, float) for column in device.bufdata[:2])


def _set_up_recording(device: object, axis: str, cycles: int) -> None:
    device.WSL(1, 1)
    device.WGC(1, cycles)
    device.WTR(1, 1, 0)
    device.RTR(1)
    device.DRC([1, 2], [axis, axis], [1, 2])
    device.DRT(0, 9, 0)
    device.WGO(1, 1)


def frequency_summary(measured: FrequencyResponse, model: FittedModel,
                      frame_rate: float = 25.0, source: str = "fmu") -> dict:
    """What a frequency-response check found (the content of ``freqresp.json`` but the
    environment): measured, fitted and model bandwidths (Hz), the fitted and reference models,
    the resonance, the per-frequency gain (dB) and phase (deg) errors, and the margins of the
    visual loop at ``frame_rate`` (frames/s) with the fitted and with the model mirror. The
    per-frequency errors are ``response_errors``."""
    comparison = compare(measured, model)
    fitted = FittedModel(**comparison["fitted_model"])
    return {
        "source": source,
        "bandwidth_hz": comparison["fitted_bandwidth_hz"],
        "bandwidth_crossing_hz": comparison["bandwidth_hz"],
        "model_bandwidth_hz": comparison["model_bandwidth_hz"],
        **{k: comparison[k] for k in ("fitted_model", "reference_model", "resonance")},
        "margins_measured_mirror": visual_loop_margins(fitted, frame_rate),
        "margins_model_mirror": visual_loop_margins(model, frame_rate),
    }


def measure_on_controller(fmu_path: Path, parameters: Mapping[str, object],
                          address: Address | str | tuple[str, int] | None, axis: str = "1",
                          unit_scale: float = 1e-6,
                          frequencies: tuple[float, ...] = (20.0, 50.0, 100.0, 200.0, 400.0,
                                                            600.0, 800.0, 1000.0, 1250.0,
                                                            1600.0, 2000.0),
                          amplitude: float = 1e-3,
                          log: Callable[[str], None] | None = None) -> FrequencyResponse:
    """Sweep a controller's axis in one guarded ``DeviceSession``: a real E-727 at ``address``
    (``HOST:PORT``, ``usb:SERIAL``, ``rs232:PORT:BAUD``), or (None) a virtual E-727 started for
    the purpose with the FMU and ``parameters``. ``amplitude`` in rad, peak to peak. The
    session sets servo on and ``VEL`` (10 rad/s) whatever an earlier one left; the mirror is
    stopped (``#24``) and the device released on every exit path; ``log`` gets the line saying
    what the session found."""
    from hardware_bridge.emulator_process import emulator_process
    from hardware_bridge.s334 import BridgeSettings, unit_name
    from hardware_bridge.session import DeviceSession

    if isinstance(address, tuple):
        address = Address("tcp", host=address[0], port=int(address[1]))
    elif isinstance(address, str):
        address = parse_address(address, "freqresp --target")
    context = (emulator_process(fmu_path, (axis, "2" if axis != "2" else "1"), unit_scale,
                                parameters) if address is None else _fixed(address))
    with context as target:
        if isinstance(target, tuple):
            target = Address("tcp", host=target[0], port=int(target[1]))
        # VEL explicitly (an earlier session may have left a crawl): the bridge's highest, so
        # that the slew limit stays out of the measured response
        velocity = BridgeSettings().max_velocity / unit_scale
        with DeviceSession.open(target, [axis], velocity=velocity, unit=unit_name(unit_scale),
                                log=log) as session:
            return measure_device(session, axis, frequencies, amplitude / unit_scale)


@contextlib.contextmanager
def _fixed(address: Address) -> Iterator[Address]:
    yield address
