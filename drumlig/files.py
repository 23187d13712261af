"""Writing records safely: plain JSON/TOML values and atomic file replacement.

Every file drumlig writes that another process may read while it is written (status,
reports, analysis tables) goes through :func:`write_atomic`: a temporary file in the same
folder, flushed, then ``os.replace``; a crash leaves the old file or the new one, never half.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def plain(value: Any, nonfinite: Any = None) -> Any:
    """``value`` with only JSON/TOML types, recursively.

    Tuples and arrays become lists, numpy scalars Python numbers, paths strings; a NaN or
    infinite float becomes ``nonfinite`` (JSON has no NaN; pass ``"keep"`` to leave it).
    """
    if isinstance(value, dict):
        return {str(k): plain(v, nonfinite) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v, nonfinite) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist(), nonfinite)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value) and nonfinite != "keep":
        return nonfinite
    return value


def write_atomic(path: str | Path, text: str, mode: int = 0o644) -> None:
    """Replace ``path`` by ``text`` atomically."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_json_atomic(path: str | Path, data: Any) -> None:
    """``data`` as indented, key-sorted JSON, replaced atomically."""
    write_atomic(path, json.dumps(plain(data), indent=2, sort_keys=True, default=str) + "\n")
