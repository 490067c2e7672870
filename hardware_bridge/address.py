"""Controller addresses: the one parser of ``HOST:PORT``, ``usb:SERIAL`` and ``rs232:PORT:BAUD``.

>>> parse_address("192.168.0.10:50000")
Address(kind='tcp', host='192.168.0.10', port=50000, serial='', comport='', baud=0)
>>> str(parse_address("rs232:/dev/ttyUSB0:115200"))
'rs232:/dev/ttyUSB0:115200'
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hardware_bridge.errors import AddressError

__all__ = ["Address", "parse_address"]

_NAME = re.compile(r"[A-Za-z0-9._~/\\-]+")  # host names, serial numbers, COM ports
_DIGITS = re.compile(r"[0-9]{1,8}")
_FORMS = "HOST:PORT (port 1..65535), usb:SERIAL or rs232:PORT:BAUD"


@dataclass(frozen=True)
class Address:
    """Where a PI controller is: TCP (``host``, ``port``; the E-727 listens on 50000), USB
    (``serial``) or RS-232 (``comport``, ``baud`` in bit/s), the last two through PI's native
    GCS library."""

    kind: str  # "tcp" | "usb" | "rs232"
    host: str = ""
    port: int = 0
    serial: str = ""
    comport: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "usb":
            return f"usb:{self.serial}"
        if self.kind == "rs232":
            return f"rs232:{self.comport}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{host}:{self.port}"


def parse_address(text: str, field: str = "address") -> Address:
    """An ``Address`` from its text.

    Parameters
    ----------
    text : str
        ``HOST:PORT`` (``[::1]:50000`` for IPv6), ``usb:SERIAL`` or ``rs232:PORT:BAUD``.
    field : str
        The name of the setting, for the error message (e.g. ``scenario hardware.address``).

    Raises
    ------
    AddressError
        A ValueError naming ``field``, the accepted forms and the text found.
    """
    if not isinstance(text, str):
        raise AddressError(f"{field} must be a string {_FORMS}, got {text!r}")
    kind, _, rest = text.partition(":")
    if kind == "usb":
        if _NAME.fullmatch(rest):
            return Address("usb", serial=rest)
    elif kind == "rs232":
        comport, _, baud = rest.rpartition(":")
        if _NAME.fullmatch(comport) and _DIGITS.fullmatch(baud) and 0 < int(baud) <= 10**7:
            return Address("rs232", comport=comport, baud=int(baud))
    else:
        return _tcp(text, field)
    raise AddressError(f"{field} must be {_FORMS}, got {text!r}")


def _tcp(text: str, field: str) -> Address:
    host, sep, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
        valid_host = bool(re.fullmatch(r"[0-9A-Fa-f:.]+", host))
    else:
        valid_host = bool(_NAME.fullmatch(host))
    if not sep or not valid_host or not _DIGITS.fullmatch(port) or not 0 < int(port) < 65536:
        raise AddressError(f"{field} must be {_FORMS}, got {text!r}")
    return Address("tcp", host=host, port=int(port))
