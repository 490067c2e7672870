"""The errors of the PI bridge, one family: what went wrong with the controller, and how the
run that met it ends (``status``, written to its ``summary.json``).

No pipython here, so that the closed loop and the CLI can catch these without loading it.
"""

from __future__ import annotations

from lasersteer.errors import LasersteerError

__all__ = ["AddressError", "BridgeError", "DeviceError", "LinkLost", "LoopStalled"]


class BridgeError(LasersteerError, RuntimeError):
    """The controller refused, failed or went silent; the message says whether the mirror was
    stopped (see ``session.StopReport``).

    Attributes
    ----------
    status : str
        The status of a run that ends on this error (``device_error``, ``link_lost``,
        ``watchdog``).
    code : int or None
        The GCS error code, where the controller reported one.
    """

    status = "device_error"

    def __init__(self, message: str, *, code: int | None = None):
        super().__init__(message)
        self.code = code

    def reworded(self, message: str) -> BridgeError:
        """The same kind of error (class and code) with a new message."""
        return type(self)(message, code=self.code)


class DeviceError(BridgeError):
    """The controller answered with a GCS error (``code``), e.g. 10: stopped by a command."""

    status = "device_error"


class LinkLost(BridgeError):  # noqa: N818 - reads as what happened
    """The connection closed or reset, or the controller did not answer within the timeout."""

    status = "link_lost"


class LoopStalled(BridgeError):  # noqa: N818 - reads as what happened
    """The watchdog stopped the mirror: the loop made no step within ``BridgeSettings.watchdog``."""

    status = "watchdog"


class AddressError(LasersteerError, ValueError):
    """A controller address that is not ``HOST:PORT``, ``usb:SERIAL`` or ``rs232:PORT:BAUD``."""
