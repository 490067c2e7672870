"""The virtual E-727 in a process of its own, as a real controller would be: its real-time
thread stays off the caller's interpreter lock. Used by the hardware-in-the-loop runs and the
frequency-response command."""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
from collections.abc import Iterator, Mapping
from pathlib import Path

from hardware_bridge.errors import BridgeError

__all__ = ["emulator_process"]


@contextlib.contextmanager
def emulator_process(fmu_path: Path, axes: tuple[str, str] = ("1", "2"), unit: float = 1e-6,
                     parameters: Mapping[str, object] | None = None,
                     start_timeout: float = 30.0) -> Iterator[tuple[str, int]]:
    """Serve a virtual E-727 on a free loopback port; yields its (host, port)."""
    context = multiprocessing.get_context("spawn")
    ours, theirs = context.Pipe()
    process = context.Process(target=_serve, daemon=True, args=(
        theirs, str(fmu_path), tuple(axes), unit, dict(parameters or {})))
    process.start()
    try:
        if not ours.poll(start_timeout):
            raise BridgeError(f"the virtual E-727 did not start within {start_timeout:g} s")
        answer = ours.recv()
        if isinstance(answer, str):
            raise BridgeError(f"the virtual E-727 did not start: {answer}")
        yield answer
    finally:
        with contextlib.suppress(OSError):
            ours.send("stop")
        process.join(10.0)
        if process.is_alive():
            process.terminate()


def _serve(conn: object, fmu_path: str, axes: tuple, unit: float, parameters: dict) -> None:
    """Child process: serve until told to stop (or the parent goes away). A Ctrl-C in the
    terminal reaches the whole process group: like a real controller, the emulator ignores it,
    so that the bridge can still stop the mirror; the parent ends it through the pipe."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        from hardware_bridge.virtual_e727 import VirtualE727Server

        server = VirtualE727Server("127.0.0.1", 0, fmu_path=fmu_path, axes=axes, unit=unit,
                                   parameters=parameters)
        server.start()
    except Exception as error:  # noqa: BLE001 - reported to the parent
        conn.send(f"{type(error).__name__}: {error}")
        return
    try:
        conn.send(server.address)
        conn.recv()
    except (EOFError, OSError):
        pass
    finally:
        server.stop()
