"""Small shared helpers: atomic writes, output folders, JSON-safe values, numbers shown in messages."""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

from .errors import InputError

_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write text to path via a temp file in the same folder and a rename."""
    atomic_write_bytes(path, text.encode())


def shown(value: Any) -> str:
    """A value for an error message: numpy scalars as plain Python numbers (never
    ``np.float64(nan)``), an empty cell as ``empty``, text quoted."""
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        try:
            value = value.item()
        except (TypeError, ValueError):
            pass
    if value is None:
        return "empty"
    if isinstance(value, float):
        return "empty" if math.isnan(value) else format(value, "g")
    if isinstance(value, (int, bool)):
        return str(value)
    return repr(str(value))


def fmt_num(v: Any, fmt: str = ".4g", *, nan: str = "nan", floats_only: bool = False, cell: bool = False) -> str:
    """A value for the terminal or a report: a number formatted with ``fmt``, NaN as ``nan``, anything
    that is not a number as ``str(v)``.

    ``floats_only``: only floats are formatted; ints, bools and text as ``str(v)`` (as `rkbcal run`
    prints a case's values).  ``cell``: a report cell: None and text reading nan/none/<na> as ``nan``,
    bools as yes/no, ints as they are, and with the default ``fmt`` a whole number below 1e6 as an integer."""
    if cell:
        if v is None:
            return nan
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, int):
            return str(v)
    elif floats_only and not isinstance(v, float):
        return str(v)
    try:
        f = float(v)
    except (TypeError, ValueError):
        s = str(v)
        return nan if cell and s.lower() in ("nan", "none", "<na>") else s
    if math.isnan(f):
        return nan
    if cell and f.is_integer() and abs(f) < 1e6 and fmt == ".4g":
        return str(int(f))
    return format(f, fmt)


def csv_header(path: str | os.PathLike) -> list[str]:
    """The first row of a CSV file as written (a BOM dropped; [] when it cannot be read): the
    column names before pandas renames a repeated one to ``name.1``."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            return next(csv.reader(fh), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return []


def duplicate_column(header) -> str | None:
    """The first column name a CSV header repeats, or None."""
    seen = set()
    for name in header:
        if name in seen:
            return name
        seen.add(name)
    return None


def check_columns_once(header, file: str) -> None:
    """InputError, one line, when a CSV header names a column twice (which one would count?)."""
    dup = duplicate_column(header)
    if dup is not None:
        raise InputError(f"column {dup!r} appears twice; allowed: each column once", file=file, field=dup)


_OS_ALLOWED: Mapping[int | None, str] = MappingProxyType(
    {
        errno.ENAMETOOLONG: "a shorter path (at most 255 bytes per name)",
        errno.EACCES: "a path this user may use",
        errno.EPERM: "a path this user may use",
        errno.EROFS: "a path on a writable file system",
        errno.ENOSPC: "free space on the device",
        errno.EDQUOT: "free quota on the device",
        errno.ELOOP: "a path without a symbolic link loop",
        errno.ENOTDIR: "a path whose folders are folders",
        errno.EISDIR: "a file, not a directory",
    }
)


def os_error_input(exc: OSError) -> InputError | None:
    """An OSError about a path the user gave (it names a file: too long, not permitted, a read-only
    or full device, ...) as the one-line InputError; None for one that names no file."""
    if exc.filename is None:
        return None
    why = exc.strerror or type(exc).__name__
    allowed = _OS_ALLOWED.get(exc.errno, "a path this system can use")
    return InputError(f"{why}; allowed: {allowed}", file=shown_path(exc.filename))


def shown_path(path) -> str:
    """A path for a message: at most 160 characters (a path too long for the system is longer)."""
    text = os.fsdecode(path) if isinstance(path, (bytes, os.PathLike)) else str(path)
    return text if len(text) <= 160 else f"{text[:80]}...{text[-60:]} ({len(text)} characters)"


def first_existing(path: str | os.PathLike) -> Path:
    """The path itself, or its nearest ancestor that exists."""
    p = Path(os.path.abspath(os.fspath(path)))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def path_problem(path: str | os.PathLike, exc: OSError | None = None) -> str:
    """Why a directory cannot be made or written at ``path``, in words (the first existing
    ancestor that is a file, read-only, or refuses new entries)."""
    p = Path(os.path.abspath(os.fspath(path)))
    if p.exists() and not p.is_dir():
        return "is a file, not a directory"
    anc = first_existing(p)
    if anc != p and not anc.is_dir():
        return f"{anc} is a file, not a directory"
    if not os.access(anc, os.W_OK | os.X_OK):
        return f"{anc} is not writable"
    why = (exc.strerror if exc is not None and exc.strerror else str(exc)) if exc is not None else "not writable"
    return f"cannot create or write it in {anc} ({why})" if anc != p else f"cannot write in it ({why})"


def ensure_dir(
    path: str | os.PathLike, *, field: str | None = None, hint: str = "a directory in a writable place"
) -> Path:
    """Make the directory ``path`` (and its parents); InputError, one line, when it is a file,
    lies under a file, or cannot be made or written (/proc, /sys, a read-only mount)."""
    p = Path(path)
    if p.is_dir() and os.access(p, os.W_OK | os.X_OK):
        return p
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{path_problem(p, exc)}; allowed: {hint}", file=str(p), field=field) from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"{path_problem(p)}; allowed: {hint}", file=str(p), field=field)
    return p


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    ensure_dir(path.parent)
    if path.is_dir():
        raise InputError("is a directory, not a file; allowed: a file path", file=str(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise InputError(
            f"cannot write: {path_problem(path.parent, exc)}; allowed: a writable place", file=str(path)
        ) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            os.fchmod(fh.fileno(), 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual mode
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):  # disk full, a directory in the way, ...: nothing half-written is left
            raise InputError(f"cannot write: {exc.strerror or exc}", file=str(path)) from None
        raise


def atomic_write_json(path: str | os.PathLike, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, default=_json_default) + "\n")


def atomic_write_csv(path: str | os.PathLike, frame) -> None:
    """Write a pandas DataFrame as CSV atomically (no index)."""
    atomic_write_text(path, frame.to_csv(index=False, lineterminator="\n"))


def clean_json(obj: Any) -> Any:
    """Recursively make plain JSON types; NaN/inf become None."""
    import numpy as np

    if isinstance(obj, Mapping):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean_json(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def _json_default(obj: Any):
    try:
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def swap_dir(new: Path, dest: Path, aside: Path) -> None:
    """Put the folder ``new`` at ``dest``, replacing what is there, so that whatever fails ``dest``
    holds the old folder or the new one, whole: the old one is renamed to ``aside``, the new one
    into place, then the aside deleted; if the second rename fails the aside is renamed back.
    (Deleting the old folder first lost it whenever the rename then failed.) Raises the OSError;
    after one, ``aside`` exists only if putting the old folder back failed too."""
    moved = False
    if dest.exists():
        if aside.exists():  # left by an earlier process of this pid that died mid-swap
            shutil.rmtree(aside)
        os.replace(dest, aside)
        moved = True
    try:
        os.replace(new, dest)
    except BaseException:
        if moved:
            os.replace(aside, dest)
        raise
    if moved:
        shutil.rmtree(aside, ignore_errors=True)  # the new folder is in place: the old one is garbage


def template_dir() -> Path:
    """The folder of the Jinja2 templates: ``rkbcal/templates`` in an installed wheel (pyproject.toml maps the
    source tree's top-level ``templates/`` there), else that ``templates/`` beside the package."""
    here = Path(__file__).resolve().parent
    for folder in (here / "templates", here.parent / "templates"):
        if (folder / "rcm.in.j2").is_file():
            return folder
    raise FileNotFoundError(f"no templates/rcm.in.j2 in {here} or {here.parent}: a broken install of rkbcal")
