"""Built FMUs as bytes, to run where they cannot be built: a Dask worker on a machine without
a C compiler (or without the sources) gets the very files that the study built.

``FmuBundle.read`` takes the files; ``unpack`` writes them once per process into a folder
named after their digest (atomically: concurrent workers on one machine share it) and returns
their paths, the same mapping ``fmu.build.build_fmus`` returns.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["FmuBundle"]


@dataclass(frozen=True)
class FmuBundle:
    """FMU files by model name (``{"MirrorS334": b"PK...", ...}``)."""

    files: dict[str, bytes]
    digest: str = field(init=False)

    def __post_init__(self) -> None:
        digest = hashlib.sha256()
        for name in sorted(self.files):
            digest.update(name.encode() + b"\0" + self.files[name])
        object.__setattr__(self, "digest", digest.hexdigest()[:16])

    @classmethod
    def read(cls, paths: dict[str, Path]) -> FmuBundle:
        """The FMUs at ``paths`` (model name -> .fmu file)."""
        return cls({name: Path(path).read_bytes() for name, path in paths.items()})

    def unpack(self, root: Path | None = None) -> dict[str, Path]:
        """The FMUs as files under ``root`` (default the system's temp folder), written once."""
        folder = Path(root or tempfile.gettempdir()) / f"lasersteer-fmus-{self.digest}"
        folder.mkdir(parents=True, exist_ok=True)
        paths = {}
        for name, content in self.files.items():
            path = folder / f"{name}.fmu"
            if not (path.is_file() and path.stat().st_size == len(content)):
                partial = folder / f".{name}.{os.getpid()}.partial"
                partial.write_bytes(content)
                os.replace(partial, path)
            paths[name] = path
        return paths
