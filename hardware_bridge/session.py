"""One guarded session with a PI controller over pipython, shared by the S-334 bridge and the
frequency-response check.

``DeviceSession.open(address, axes)`` connects (with a connect timeout, and an answer timeout
shorter than pipython's 7 s), starts from whatever state an earlier session left (reads and
clears the error, stops running wave generators, servo on, ``VEL`` set explicitly) and says what
it found; ``call`` is the one choke point of every exchange (typed errors: ``LinkLost``,
``DeviceError``); ``stop`` sends ``#24`` without ever waiting on a stalled exchange and reports
honestly whether the controller confirmed it; ``close`` (and leaving the ``with`` block, on any
path) stops and releases the pipython device.

Why the stop can go beside a stalled exchange: pipython holds its lock from sending a command
until its answer is complete, and writes each command with one ``send`` call, so while an
exchange waits for its answer the session's socket is at a line start and a bare ``#24`` byte
written there is framed as the controller expects. A second TCP connection then asks ``ERR?``
to confirm that the controller is alive and processed a ``#24``.

Example
-------
>>> with DeviceSession.open("192.168.0.10:50000", ["A", "B"]) as session:  # doctest: +SKIP
...     position = session.call("POS?", session.device.qPOS, ["A", "B"])
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from pipython import GCSDevice, GCSError
from pipython.pidevice.interfaces.pigateway import PI_CONTROLLER_CODEPAGE, PIGateway
from pipython.pidevice.interfaces.pisocket import PISocket

from hardware_bridge.address import Address, parse_address
from hardware_bridge.errors import BridgeError, DeviceError, LinkLost

__all__ = ["DeviceSession", "FoundState", "GuardedSocket", "StopReport", "connect",
           "connect_tcp", "release_device", "ANSWER_TIMEOUT", "CONNECT_TIMEOUT", "STOP_TIMEOUT"]

CONNECT_TIMEOUT = 3.0  # s to open a TCP connection
ANSWER_TIMEOUT = 2.0  # s pipython waits for an answer in a session (its own default: 7 s)
STOP_TIMEOUT = 0.5  # s the stop waits for the controller to confirm #24
LOCK_WAIT = 0.05  # s the stop waits for a running exchange before it goes beside it
READ_WAIT = 0.02  # s one socket read waits for data (pipython polls reads in a loop)
STOP_ALL = b"\x18"  # #24
_LINK_CODES = (-7, -2, 1090)  # pipython: timeout, send error, data read error
T = TypeVar("T")


# ---- connecting ----

class GuardedSocket(PISocket):
    """pipython's socket gateway with a connect timeout, a closed connection reported as such
    (``ConnectionError``; pipython's own returns nothing and times out after 7 s), reads that
    wait for data instead of spinning, and a close that may be called twice."""

    def __init__(self, host: str, port: int, connect_timeout: float = CONNECT_TIMEOUT):
        self._connect_timeout = connect_timeout
        super().__init__(host=host, port=port)

    def ConnectTCPIP(self, ipaddress: str, ipport: int = 50000) -> None:  # noqa: N802 - pipython
        """Open the socket (within the connect timeout), non-blocking and without Nagle."""
        self._host, self._port = ipaddress, ipport
        self._socket = socket.create_connection((ipaddress, ipport), self._connect_timeout)
        self._socket.setblocking(False)
        self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._connected = True
        self.flush()
        self.call_connection_status_changed_callback(self)

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) of the controller."""
        return self._host, self._port

    def read(self) -> str:
        """What has arrived ('' if nothing within ``READ_WAIT``); ConnectionError once closed."""
        with contextlib.suppress(OSError, ValueError):
            select.select([self._socket], [], [], READ_WAIT)
        try:
            received = self._socket.recv(2048)
        except (BlockingIOError, InterruptedError):
            return ""
        if not received:
            raise ConnectionError(f"the controller at {self._host}:{self._port} closed the "
                                  "connection")
        return received.decode(PI_CONTROLLER_CODEPAGE, errors="ignore")

    def flush(self) -> None:
        """Drop what has arrived (pipython's own loops forever on a closed socket)."""
        while True:
            try:
                if not self._socket.recv(2048):
                    return
            except (BlockingIOError, InterruptedError):
                return

    def send_raw(self, data: bytes) -> None:
        """Write ``data`` as it is, beside pipython's lock (for ``#24`` only)."""
        if self._socket.send(data) != len(data):
            raise ConnectionError("the stop byte was not written")

    def close(self) -> None:
        if self._connected:
            with contextlib.suppress(OSError):
                super().close()
            self._connected = False


def connect_tcp(host: str, port: int, connect_timeout: float = CONNECT_TIMEOUT,
                answer_timeout: float = ANSWER_TIMEOUT) -> GCSDevice:
    """A pipython GCSDevice over TCP (``GuardedSocket``, no native library); ``connect_timeout``
    (s) to open the connection, ``answer_timeout`` (s) for each answer, pipython's first
    (``CSV?``) included."""
    # pipython tells every device ever made in this process about each new connection (a
    # class-level list); a device that was dropped without release_device() then fails on
    # its closed socket inside our connect. Keep them out of this connection's notice.
    others = list(PIGateway._connection_status_changed_callbacks)
    PIGateway._connection_status_changed_callbacks.clear()
    try:
        gateway = GuardedSocket(host, port, connect_timeout)
    finally:
        PIGateway._connection_status_changed_callbacks[:0] = others
    gateway.settimeout(int(answer_timeout * 1000))
    try:
        return GCSDevice(gateway=gateway)
    except BaseException:
        gateway.close()
        raise


def connect(address: str | Address, connect_timeout: float = CONNECT_TIMEOUT,
            answer_timeout: float = ANSWER_TIMEOUT) -> GCSDevice:
    """A connected pipython GCSDevice: TCP through ``GuardedSocket``; ``usb:`` and ``rs232:``
    through PI's native GCS library where it is installed (pipython's ``GCSDevice("E-727")``).
    Timeouts in s."""
    address = parse_address(address) if isinstance(address, str) else address
    if address.kind == "tcp":
        return connect_tcp(address.host, address.port, connect_timeout, answer_timeout)
    device = GCSDevice("E-727")
    if address.kind == "usb":
        device.ConnectUSB(serialnum=address.serial)
    else:
        device.ConnectRS232(comport=address.comport, baudrate=address.baud)
    return device


def release_device(device: Any) -> None:
    """Close a pipython GCSDevice for good.

    pipython keeps every device's connection callback in a class-level list, so a device that
    is merely dropped is still called when the next connection opens, on its closed socket.
    Unregister it, close the gateway once, and make the device's own later close harmless.
    """
    PIGateway.unregister_connection_status_changed_callback(device.connection_status_changed)
    gateway = device.gcsdevice.messages.interface
    with contextlib.suppress(Exception):
        gateway.close()
    gateway.close = lambda: None


# ---- what a session found, and what a stop achieved ----

@dataclass(frozen=True)
class FoundState:
    """The controller's state when a session started (left by an earlier session or by hand).

    ``velocity`` in device units/s; ``generators_running`` None where ``#9`` did not answer.
    """

    error: int
    servo: dict[str, bool]
    velocity: dict[str, float]
    generators_running: bool | None

    def describe(self, unit: str = "") -> str:
        """``error 10 (Controller was stopped by command), servo off, VEL 2e+05 urad/s``."""
        parts = [f"error {self.error} ({_gcs_message(self.error)})" if self.error
                 else "no error"]
        parts.append(_per_axis("servo", {a: "on" if on else "off"
                                         for a, on in self.servo.items()}))
        parts.append(_per_axis("VEL", {a: f"{v:g}" for a, v in self.velocity.items()})
                     + (f" {unit}/s" if unit else ""))
        if self.generators_running:
            parts.append("a wave generator running")
        return ", ".join(parts)


def _per_axis(label: str, values: dict[str, str]) -> str:
    if len(set(values.values())) == 1:
        return f"{label} {next(iter(values.values()))}"
    return f"{label} " + ", ".join(f"{axis} {value}" for axis, value in values.items())


@dataclass(frozen=True)
class StopReport:
    """What a stop (``#24``) achieved: ``sent`` (written to a connection), ``confirmed`` (the
    controller answered after it, so it processed the stop), how (``detail``), and how long the
    stop took (``elapsed_s``, s)."""

    reason: str
    sent: bool
    confirmed: bool
    detail: str
    elapsed_s: float

    def __str__(self) -> str:
        took = f"{self.elapsed_s * 1e3:.0f} ms"
        if self.confirmed:
            return f"stopped the mirror (#24 confirmed: {self.detail}; {took})"
        if self.sent:
            return (f"#24 sent but not confirmed ({self.detail}; {took}): the bridge cannot "
                    "tell whether it stopped the mirror")
        return (f"#24 not delivered ({self.detail}): the bridge has not stopped the mirror "
                "(a running E-727 holds its last target)")


# ---- the session ----

class DeviceSession:
    """A guarded session with one PI controller (see the module docstring).

    Parameters
    ----------
    device : pipython GCSDevice
        Connected (``connect``); the session releases it in ``close``.
    axes : sequence of str
        The controller's axis names this session commands.
    answer_timeout : float
        Seconds pipython waits for an answer before the link counts as lost.
    unit : str
        Device unit of the axes, for reports (e.g. ``urad``).
    log : callable, optional
        Receives one-line reports (what the session found, stops).
    """

    def __init__(self, device: Any, axes: Sequence[str], *,
                 answer_timeout: float = ANSWER_TIMEOUT, unit: str = "",
                 log: Callable[[str], None] | None = None):
        self.device = device
        self.axes = [str(a) for a in axes]
        self.unit = unit
        self.answer_timeout = answer_timeout
        self.lock = threading.RLock()
        self.identity = ""
        self.found: FoundState | None = None
        self.stop_report: StopReport | None = None
        self._log = log or (lambda line: None)
        self._stop_lock = threading.Lock()
        self._stopped: tuple[type[BridgeError], str] | None = None
        self._closed = False
        device.gcsdevice.messages.timeout = int(answer_timeout * 1000)

    @classmethod
    def open(cls, target: str | Address | Callable[[], Any], axes: Sequence[str], *,
             velocity: float | None = None, answer_timeout: float = ANSWER_TIMEOUT,
             unit: str = "", log: Callable[[str], None] | None = None) -> DeviceSession:
        """Connect to ``target`` (an address, or a callable returning a connected pipython
        device), start from any state (``start``) and return the session; on any failure the
        device is stopped and released before the error is raised.

        ``velocity``: the ``VEL`` to set on every axis (device units/s), None to leave it.

        Raises
        ------
        LinkLost
            No connection (refused, timed out), or the controller went silent.
        DeviceError
            The controller refused the session's set-up (e.g. unknown axes).
        """
        where = str(target) if isinstance(target, str | Address) else "the controller"
        try:
            device = target() if callable(target) else connect(target,
                                                               answer_timeout=answer_timeout)
        except (OSError, GCSError) as error:
            raise LinkLost(f"cannot connect to {where}: {_describe(error)}") from error
        session = cls(device, axes, answer_timeout=answer_timeout, unit=unit, log=log)
        try:
            session.start(velocity)
        except BridgeError as error:
            report = session.close(f"session start failed: {error}")
            raise error.reworded(f"{error}; {report}") from error
        except BaseException:
            session.close("session start interrupted")
            raise
        return session

    def __enter__(self) -> DeviceSession:
        return self

    def __exit__(self, kind: type | None, error: BaseException | None, _tb: object) -> None:
        self.close("session closed" if error is None else _describe(error))

    # ---- start ----

    def start(self, velocity: float | None = None) -> str:
        """Read what an earlier session left, then set everything explicitly: error cleared,
        wave generators stopped, servo on, ``VEL`` = ``velocity``. Logs and returns the line
        ``found: ...; set: ...``."""
        device = self.device
        device.errcheck = False  # a pending error must not fail the first query
        error = int(self.call("ERR?", device.qERR))
        device.errcheck = True
        self.identity = str(self.call("*IDN?", device.qIDN)).strip()
        self._check_axes()
        self.found = FoundState(error, dict(self.call("SVO?", device.qSVO, self.axes)),
                                {a: float(v) for a, v in
                                 self.call("VEL?", device.qVEL, self.axes).items()},
                                self._generators_running())
        done = ["error cleared" if error else "no error to clear"]
        if self.found.generators_running:
            self.call("#24", device.StopAll, noraise=True)
            done.append("wave generators stopped (#24)")
        self.call("SVO", device.SVO, self.axes, [True] * len(self.axes))
        done.append("servo on")
        if velocity is not None:
            self.call("VEL", device.VEL, self.axes, [velocity] * len(self.axes))
            done.append(f"VEL {velocity:g}" + (f" {self.unit}/s" if self.unit else ""))
        line = f"{self._name()}: found: {self.found.describe(self.unit)}; set: {', '.join(done)}"
        self._log(line)
        return line

    def _name(self) -> str:
        fields = [f.strip() for f in self.identity.split(",")]
        name = fields[1] if len(fields) > 1 else (fields[0] or "controller")
        interface = self.device.gcsdevice.messages.interface
        if isinstance(interface, GuardedSocket):
            return f"{name} at {interface.address[0]}:{interface.address[1]}"
        return name

    def _check_axes(self) -> None:
        known = [str(a) for a in self.call("SAI?", self.device.qSAI)]
        unknown = [a for a in self.axes if a not in known]
        if unknown:
            raise DeviceError(f"axes {unknown} are not axes of the controller, which has "
                              f"{known} (set hardware.axes)", code=15)

    def _generators_running(self) -> bool | None:
        try:
            running = self.call("#9", self.device.IsGeneratorRunning)
        except DeviceError:
            return None
        return any(bool(v) for v in running.values())

    def travel(self) -> dict[str, tuple[float, float]]:
        """Per axis (TMN?, TMX?), device units; DeviceError unless finite with min < max."""
        low = self.call("TMN?", self.device.qTMN, self.axes)
        high = self.call("TMX?", self.device.qTMX, self.axes)
        travel = {a: (float(low[a]), float(high[a])) for a in self.axes}
        for axis, (lo, hi) in travel.items():
            if not (lo < hi and abs(lo) < 1e300 and abs(hi) < 1e300):
                raise DeviceError(f"axis {axis}: the controller reports a travel of "
                                  f"[{lo:g}, {hi:g}] (TMN?/TMX?), not a usable range")
        return travel

    # ---- exchanges ----

    def call(self, what: str, function: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run one pipython exchange under the session lock; the one choke point.

        Raises
        ------
        LinkLost
            The connection closed or reset, or no answer within the answer timeout.
        DeviceError
            The controller reported a GCS error (``code``), or its answer could not be read.
        BridgeError
            (the class given to ``stop``) The session was stopped: no further commands.
        """
        with self.lock:
            if self._stopped is not None:
                kind, message = self._stopped
                raise kind(message)
            try:
                return function(*args, **kwargs)
            except GCSError as error:
                raise _typed(what, error, self.answer_timeout) from error
            except OSError as error:
                raise LinkLost(f"{what}: {_describe(error)}") from error
            except (ValueError, IndexError, KeyError) as error:
                raise DeviceError(f"{what}: the controller's answer could not be read "
                                  f"({_describe(error)})") from error

    def check_errors(self, what: str = "ERR?") -> None:
        """One ``ERR?``; DeviceError if the controller reports an error."""
        code = int(self.call(what, self.device.qERR))
        if code:
            raise DeviceError(f"the controller reports error {code} ({_gcs_message(code)})",
                              code=code)

    # ---- stop and close ----

    def stop(self, reason: str, kind: type[BridgeError] = BridgeError) -> StopReport:
        """Stop all axes (``#24``) and report whether the controller confirmed it.

        Never waits on a stalled exchange for more than ``LOCK_WAIT`` (then ``#24`` goes beside
        it, see the module docstring), nor on the controller for more than about
        ``STOP_TIMEOUT`` per connection tried. After a stop every ``call`` raises ``kind``.
        """
        with self._stop_lock:
            if self.stop_report is not None and self.stop_report.confirmed:
                return self.stop_report
            if self._stopped is None:
                self._stopped = (kind, f"the mirror was stopped ({reason}); no further "
                                       "commands in this session")
            start = time.monotonic()
            sent, confirmed, detail = self._stop_now()
            report = StopReport(reason, sent, confirmed, detail, time.monotonic() - start)
            if self.stop_report is None or report.sent >= self.stop_report.sent:
                self.stop_report = report
            return self.stop_report

    def _stop_now(self) -> tuple[bool, bool, str]:
        messages = self.device.gcsdevice.messages
        inner = getattr(messages, "_lock", None)  # pipython's lock, held during an exchange
        if self.lock.acquire(timeout=LOCK_WAIT):
            try:
                if inner is None or inner.acquire(timeout=LOCK_WAIT):
                    try:
                        result = self._stop_in_session(messages)
                    finally:
                        if inner is not None:
                            inner.release()
                    return self._or_on_second_connection(result, messages.interface)
            finally:
                self.lock.release()
        return self._stop_beside_session(messages.interface)

    @staticmethod
    def _or_on_second_connection(result: tuple[bool, bool, str],
                                 interface: Any) -> tuple[bool, bool, str]:
        """An unconfirmed stop on the session's connection, tried again on a second one (the
        session's socket may be dead while the controller is not)."""
        sent, confirmed, detail = result
        if confirmed or not isinstance(interface, GuardedSocket):
            return result
        sent2, confirmed2, detail2 = _stop_on_second_connection(*interface.address)
        return sent or sent2, confirmed2, f"{detail}; {detail2}"

    def _stop_in_session(self, messages: Any) -> tuple[bool, bool, str]:
        """#24 then ERR? on the session's connection (the lock is ours)."""
        timeout, errcheck = messages.timeout, messages.errcheck
        messages.timeout, messages.errcheck = int(STOP_TIMEOUT * 1000), False
        try:
            with contextlib.suppress(Exception):
                messages.interface.flush()  # stale answers of an exchange that timed out
            try:
                self.device.StopAll()
            except Exception as error:  # noqa: BLE001 - reported
                return False, False, _describe(error)
            try:
                code = int(self.device.qERR())
            except GCSError as error:
                if error.val == -7:
                    return True, False, f"no answer to ERR? within {STOP_TIMEOUT:g} s"
                return True, False, f"ERR? after it failed ({_describe(error)})"
            except Exception as error:  # noqa: BLE001 - reported
                return True, False, f"ERR? after it failed ({_describe(error)})"
            return True, True, f"ERR? answered {code}"
        finally:
            messages.timeout, messages.errcheck = timeout, errcheck

    def _stop_beside_session(self, interface: Any) -> tuple[bool, bool, str]:
        """#24 written beside a stalled exchange, then confirmed on a second connection."""
        if not isinstance(interface, GuardedSocket):
            try:
                interface.send(chr(24))
            except Exception as error:  # noqa: BLE001 - reported
                return False, False, f"beside a stalled exchange: {_describe(error)}"
            return True, False, "written beside a stalled exchange, no second connection " \
                                "to confirm it on this interface"
        try:
            interface.send_raw(STOP_ALL)
            first = "written beside a stalled exchange"
        except OSError as error:
            first = f"not written on the session's socket ({_describe(error)})"
        sent, confirmed, second = _stop_on_second_connection(*interface.address)
        return (sent or first.startswith("written")), confirmed, f"{first}; {second}"

    def close(self, reason: str = "session closed") -> StopReport | None:
        """Stop (unless a stop was confirmed already) and release the pipython device; never
        raises. Returns the last stop report."""
        if self._closed:
            return self.stop_report
        self._closed = True
        try:
            if self.stop_report is None or not self.stop_report.confirmed:
                self.stop(reason)
        finally:
            release_device(self.device)
        return self.stop_report


def _stop_on_second_connection(host: str, port: int) -> tuple[bool, bool, str]:
    """Send ``#24`` and ``ERR?`` on a new TCP connection: (sent, confirmed, detail)."""
    deadline = time.monotonic() + STOP_TIMEOUT
    try:
        with socket.create_connection((host, port), timeout=STOP_TIMEOUT) as conn:
            conn.sendall(STOP_ALL + b"ERR?\n")
            received = b""
            while not received.endswith(b"\n") and time.monotonic() < deadline:
                conn.settimeout(max(deadline - time.monotonic(), 1e-3))
                chunk = conn.recv(64)
                if not chunk:
                    break
                received += chunk
    except TimeoutError:
        return True, False, f"second connection: no answer within {STOP_TIMEOUT:g} s"
    except OSError as error:
        return False, False, f"second connection: {_describe(error)}"
    answer = received.decode("ascii", errors="replace").strip()
    if not received.endswith(b"\n"):
        return True, False, f"second connection: no answer within {STOP_TIMEOUT:g} s"
    return True, True, f"on a second connection, ERR? answered {answer}"


def _typed(what: str, error: GCSError, timeout: float) -> BridgeError:
    code = int(error.val) if isinstance(error.val, int) else None
    if code == -7:
        return LinkLost(f"{what}: no answer from the controller within {timeout:g} s",
                        code=code)
    if code in _LINK_CODES:
        return LinkLost(f"{what}: no usable answer from the controller ({error})", code=code)
    return DeviceError(f"{what}: the controller reports {error}", code=code)


def _gcs_message(code: int) -> str:
    return str(GCSError(code)).removesuffix(f" {code}")


def _describe(error: BaseException) -> str:
    text = str(error)
    return f"{type(error).__name__}: {text}" if text else type(error).__name__
