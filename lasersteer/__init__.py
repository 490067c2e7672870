"""The project's own bottom floor: what every other package may import (the standard library
only), today the exception family (``lasersteer.errors``)."""

from lasersteer.errors import LasersteerError

__all__ = ["LasersteerError"]
