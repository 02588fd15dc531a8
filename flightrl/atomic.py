"""Atomic file writes: a temp file in the same folder, fsync, then one rename.

A reader (or a resumed run) sees the old file or the new one, never half of one. On failure
(disk full, read-only) the temp file is removed, the target is untouched and the OSError names
the target. Temp files are `.<name>.tmp<pid>` (`.<name>.<tag>.tmp<pid>` for `staged` and
`temp_path`): `flightrl.training.offpolicy` sweeps up those of killed runs.

Every flightrl module that writes a file goes through here:

- `write(path, fill)`: `fill(f)` writes to a binary file object (streamed, no copy in memory);
- `write_bytes`, `write_text`, `savez` (numpy .npz), `torch_save`, `copy`;
- `staged(path)`: a context manager giving a temp path, for writers that open files by name;
- `temp_path(path)` / `commit(tmp, path)` / `discard(tmp)`: the same in three steps, for a file
  that is written over time and finished elsewhere (a Rerun recording, finished on a thread).

New files get the usual permissions (0666 less the umask: 0644 under the common umask 022).
"""

from __future__ import annotations

import contextlib
import io
import os
import secrets
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, BinaryIO


def _error(path: Path, e: OSError) -> OSError:
    return OSError(f"cannot write {path}: {e.strerror or e}")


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
        raise _error(path, e) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    write(path, lambda f: f.write(data))


def write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    write(path, lambda f: f.write(text.encode(encoding)))


def savez(path: str | os.PathLike, arrays: Mapping[str, Any], compress: bool = False) -> None:
    """np.savez (or np.savez_compressed), atomically; streamed into the temp file."""
    import numpy as np

    save = np.savez_compressed if compress else np.savez
    write(path, lambda f: save(f, **arrays))


def torch_save(obj, path: str | os.PathLike) -> None:
    """torch.save, atomically. Serialised in memory first: torch.save into a file on a full disk
    fails with a cryptic RuntimeError ("unexpected pos")."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    write_bytes(path, buf.getvalue())


def copy(src: str | os.PathLike, dst: str | os.PathLike, chunk: int = 1 << 20) -> None:
    """Copy the file `src` to `dst` atomically (OSError names `src` if it cannot be read)."""
    try:
        source = open(src, "rb")  # noqa: SIM115 - closed below
    except OSError as e:
        raise OSError(f"cannot read {src}: {e.strerror or e}") from None
    with source:
        write(dst, lambda f: _copy_stream(source, f, chunk))


def _copy_stream(src: BinaryIO, dst: BinaryIO, chunk: int) -> None:
    while block := src.read(chunk):
        dst.write(block)


def temp_path(path: str | os.PathLike) -> Path:
    """Create an empty temp file beside `path` for a writer that opens it by name; finish it with
    `commit(tmp, path)` or drop it with `discard(tmp)`. The name is unique in this process."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(3)}.tmp{os.getpid()}")
    try:
        with open(tmp, "xb"):
            pass
    except OSError as e:
        raise _error(path, e) from None
    return tmp


def commit(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """fsync the finished temp file and rename it onto `path`; on failure remove it."""
    tmp, path = Path(tmp), Path(path)
    try:
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise _error(path, e) from None


def discard(tmp: str | os.PathLike | None) -> None:
    """Remove a temp file from `temp_path` (nothing if it is gone or None)."""
    if tmp is not None:
        with contextlib.suppress(OSError):
            Path(tmp).unlink(missing_ok=True)


@contextlib.contextmanager
def staged(path: str | os.PathLike) -> Iterator[Path]:
    """``with staged(path) as tmp: writer(tmp)``: the file appears at `path` only if the block
    ends normally; otherwise the temp file is removed and `path` is untouched."""
    tmp = temp_path(path)
    try:
        yield tmp
    except BaseException:
        discard(tmp)
        raise
    commit(tmp, path)
