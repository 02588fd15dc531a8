"""Atomic file writes: a temp file in the same folder, fsync, then one rename.

A reader (or a resumed run) sees the old file or the new one, never half of one. On failure
(disk full, read-only) the temp file is removed, the target is untouched and the OSError names
the target. Temp files are `.<name>.tmp<pid>`: `flightrl.training.offpolicy` sweeps up those of killed runs.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def write(path: str | os.PathLike, fill: Callable[[BinaryIO], object]) -> None:
    """Write `path` atomically with `fill(f)` on a binary file object."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            fill(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise OSError(f"cannot write {path}: {e.strerror or e}") from None


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    write(path, lambda f: f.write(data))


def torch_save(obj, path: str | os.PathLike) -> None:
    """torch.save, atomically. Serialised in memory first: torch.save into a file on a full disk
    fails with a cryptic RuntimeError ("unexpected pos")."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    write_bytes(path, buf.getvalue())
