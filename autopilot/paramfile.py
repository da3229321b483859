"""Parameter files: ``NAME VALUE`` lines, ``#`` comments, written atomically.

The same format serves ``mavrace-autopilot --params``, the autopilot's persisted parameters
and ``mavrace param save|load``. A write goes to a temporary file in the same directory,
is flushed and fsynced, then renamed over the old file, so a crash at any moment leaves either
the old file or the new one, never a torn one.
"""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path


class ParamFileError(ValueError):
    """A parameter file cannot be read or has a malformed line."""


def load_param_file(path: Path) -> dict[str, float]:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ParamFileError(f"{path}: cannot be read ({getattr(e, 'strerror', None) or e})") \
            from None
    out: dict[str, float] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").replace("\t", " ").split()
        # Also accept QGroundControl's export: vehicle-id component-id NAME VALUE type.
        if len(parts) == 5 and parts[0].isdigit() and parts[1].isdigit():
            parts = parts[2:4]
        if len(parts) != 2:
            raise ParamFileError(f"{path}:{lineno}: expected 'NAME VALUE', got {raw.strip()!r}")
        name, value = parts
        try:
            v = float(value)
        except ValueError:
            raise ParamFileError(f"{path}:{lineno}: value of {name} is not a number: "
                                 f"{value!r}") from None
        if not math.isfinite(v):
            raise ParamFileError(f"{path}:{lineno}: value of {name} is not finite")
        out[name] = v
    return out


def save_param_file(path: Path, values: dict[str, float], header: str = "") -> None:
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    for name in sorted(values):
        v = values[name]
        lines.append(f"{name} {int(v) if float(v).is_integer() else repr(float(v))}")
    atomic_write(path, ("\n".join(lines) + "\n").encode())


def atomic_write(path: Path, data: bytes, mode: int = 0o644) -> None:
    """Write ``data`` to ``path`` so that a crash at any moment leaves the old file or the
    new one: a temporary file in the same directory, flushed and fsynced, renamed over the
    old one, then the directory fsynced (so the rename itself survives a power cut)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def stale_temp_files(path: Path) -> list[Path]:
    """Temporary files that :func:`atomic_write` left beside ``path`` when the process was
    killed mid-write (the real file is intact; these can be deleted)."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    return sorted(path.parent.glob(f".{path.name}.*.tmp"))


def remove_stale_temp_files(path: Path) -> int:
    """Delete :func:`stale_temp_files`; returns how many were removed."""
    n = 0
    for p in stale_temp_files(path):
        try:
            p.unlink()
            n += 1
        except OSError:
            pass
    return n
