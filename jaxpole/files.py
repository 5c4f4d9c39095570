"""Files jaxpole writes: atomically, as strict JSON, never over one of the inputs.

Every file the library and the command line write goes through here:

* `atomic_write_bytes` / `atomic_write_text`: the data go to a temporary file in the
  target's directory, are flushed to disk, and replace the target by ``os.replace``.
  A reader sees the old file or the new one, never a part; a failed write (a full disk,
  an error while the data are produced) leaves the old file as it was and no temporary
  file behind.
* `json_safe` / `write_json`: strict JSON (RFC 8259: no ``NaN`` or ``Infinity``):
  non-finite floats become ``null``, NumPy and JAX scalars and arrays become numbers
  and lists, tuples become lists.
* `check_not_input`: an output path that names one of the inputs (the same file by
  path, symbolic link or hard link) is refused before any work.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterable, Iterator
from typing import IO, Any

TMP_PREFIX = ".jaxpole-tmp-"


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w") -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing (``mode`` "w" or "wb");
    on a clean exit it replaces ``path``, on an exception it is removed and ``path``
    is left unchanged. Missing parent directories are created."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode = {mode!r} is invalid: 'w' or 'wb'")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=folder)
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        if os.path.exists(path):
            with contextlib.suppress(OSError):
                os.chmod(tmp, os.stat(path).st_mode & 0o7777)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (module docstring)."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (module docstring)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON data: dicts (string keys), lists, str, bool, int,
    finite float, None. Non-finite floats become None; NumPy/JAX scalars and arrays
    become Python numbers and (nested) lists; tuples and sets become lists; dataclass
    instances become dicts. Raises ``TypeError`` naming the type of anything else."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [json_safe(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        import dataclasses

        return json_safe(dataclasses.asdict(value))
    if hasattr(value, "tolist") and hasattr(value, "dtype"):  # NumPy / JAX
        return json_safe(value.tolist())
    if hasattr(value, "item") and callable(value.item):  # NumPy scalar types
        return json_safe(value.item())
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def dumps(value: Any, indent: int | None = 2) -> str:
    """``value`` as strict JSON text (`json_safe` first), ending in a newline."""
    return json.dumps(json_safe(value), indent=indent, allow_nan=False) + "\n"


def write_json(path: str | os.PathLike, value: Any, indent: int | None = 2) -> None:
    """Write ``value`` to ``path`` as strict JSON (`dumps`), atomically."""
    atomic_write_text(path, dumps(value, indent=indent))


def nearest_existing(path: str | os.PathLike) -> str:
    """The absolute ``path``, or its nearest ancestor that exists (where a missing
    folder would be created, and so where writability is probed)."""
    path = os.path.abspath(path)
    while not os.path.exists(path):
        parent = os.path.dirname(path)
        if parent == path:
            break
        path = parent
    return path


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """True when ``a`` and ``b`` name one file: equal resolved paths, or (both
    existing) the same inode (symbolic or hard links)."""
    a, b = os.fspath(a), os.fspath(b)
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_not_input(out_path: str | os.PathLike, inputs: Iterable[str | os.PathLike],
                    option: str = "output") -> None:
    """Raise ``ValueError`` when ``out_path`` is one of ``inputs`` (`same_file`):
    no command may replace a file it was given to read."""
    for path in inputs:
        if same_file(out_path, path):
            raise ValueError(
                f"{option} {os.fspath(out_path)!r} is one of the inputs "
                f"({os.fspath(path)!r}); allowed: a path that no input names")
