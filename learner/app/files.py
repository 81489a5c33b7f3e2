"""Writing run-folder files atomically: a reader (or a crash) sees the old file or the new one, never half."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import IO, Any, Callable


def write_atomic(path: Path, data: str | bytes | Callable[[IO[bytes]], None],
                 check: Callable[[Path], None] | None = None) -> Path:
    """Write ``data`` (text, bytes, or a function writing to a binary file) to ``path`` through a synced
    temporary file in the same folder and an atomic rename. ``check(tmp)`` may refuse the written file
    (by raising) before it replaces anything; on any failure ``path`` is untouched and the temporary
    file removed."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        try:
            with open(tmp, "wb") as f:
                if callable(data):
                    data(f)
                else:
                    f.write(data.encode() if isinstance(data, str) else data)
                f.flush()
                os.fsync(f.fileno())
        except Exception as exc:
            # torch.save reports a failed write (ENOSPC, EIO) as a RuntimeError of its own, with the
            # OSError only in the context: raise that, naming the file.
            cause = _os_error_in(exc)
            if cause is None or cause.errno is None:
                raise
            raise OSError(cause.errno, cause.strerror, str(path)) from exc
        if check is not None:
            check(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _os_error_in(exc: BaseException) -> OSError | None:
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, OSError):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def write_json_atomic(path: Path, obj: Any) -> Path:
    """``obj`` as indented, key-sorted JSON (non-finite floats become null), written atomically."""
    return write_atomic(path, json.dumps(_finite(obj), indent=2, sort_keys=True) + "\n")


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
