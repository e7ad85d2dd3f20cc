"""Crash-safe writes (temporary name, then rename) and pickle files with one-line errors on bad content.

Every file the project writes goes through :func:`atomic_write`: the data goes to ``<name>.tmp-<pid>-<n>``
in the same folder, is flushed and fsync'ed, and is renamed onto ``<name>`` only when the writer finished.
An interruption (a second Ctrl-C during a save, a kill, a full disk) leaves the previous ``<name>`` (or
none) and removes the temporary file when Python still runs its ``finally`` blocks; ``os.replace`` is
atomic on POSIX and Windows within one file system.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import pickle
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from sb3_irp.common.errors import InputError

_counter = itertools.count()


def _tmp_name(path: Path) -> Path:
    return path.with_name(f"{path.name}.tmp-{os.getpid()}-{next(_counter)}")


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", **open_kwargs: Any) -> Iterator[IO]:
    """Open a temporary file next to ``path`` for writing; on success rename it onto ``path``.

    ``mode`` is ``"wb"`` or ``"w"`` (text; ``open_kwargs`` such as ``encoding``/``newline`` go to ``open``).
    On any exception (``KeyboardInterrupt`` included) the temporary file is removed and ``path`` is left
    as it was.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write writes whole files: mode must be 'w' or 'wb', got {mode!r}")
    final = Path(os.fsdecode(path))
    tmp = _tmp_name(final)
    try:
        with open(tmp, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def save_pickle(path: str | os.PathLike, obj: Any) -> None:
    """``pickle.dump(obj)`` (highest protocol) into ``path`` through :func:`atomic_write`."""
    with atomic_write(path, "wb") as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)


def load_pickle(path: str | os.PathLike, what: str = "pickle file") -> Any:
    """``pickle.load`` of ``path``; a missing, truncated or corrupt file is an :class:`InputError` naming it."""
    p = Path(os.fsdecode(path))
    if not p.is_file():
        raise InputError(f"{what} not found: {p}")
    try:
        with open(p, "rb") as f:
            return pickle.load(f)
    except (EOFError, pickle.UnpicklingError, ValueError, IndexError, TypeError) as exc:
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{p} is truncated or not a {what} ({type(exc).__name__}: {detail})") from None
    except (AttributeError, ModuleNotFoundError, ImportError) as exc:
        detail = str(exc).splitlines()[0]
        raise InputError(f"{p}: cannot load this {what}: it refers to code that is not available ({detail})") from None


def write_text(path: str | os.PathLike, text: str) -> None:
    """``Path(path).write_text(text)`` through :func:`atomic_write` (UTF-8)."""
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(text)


def save_figure(fig: Any, path: str | os.PathLike, dpi: int = 110) -> None:
    """``fig.savefig`` into ``path`` through :func:`atomic_write` (format from the suffix, PNG without one),
    creating the parent folders; the figure is closed afterwards."""
    import matplotlib.pyplot as plt

    final = Path(os.fsdecode(path))
    final.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(final, "wb") as f:
        fig.savefig(f, format=final.suffix.lstrip(".") or "png", dpi=dpi)
    plt.close(fig)


def relative_inside(path: str | os.PathLike, root: str | os.PathLike) -> str | None:
    """``path`` relative to ``root`` in POSIX form when it lies inside ``root`` (both made absolute against the
    working directory), else None."""
    inside = os.path.relpath(os.path.abspath(os.fsdecode(path)), os.path.abspath(os.fsdecode(root)))
    return None if inside == os.pardir or inside.startswith(os.pardir + os.sep) else Path(inside).as_posix()


def recorded_path(path: str | os.PathLike, root: str | os.PathLike | None = None) -> str:
    """``path`` as a result file records it: relative to ``root`` (default: the working directory) in POSIX
    form when it lies inside it (:func:`relative_inside`), else as given.

    Result files name their inputs relative to where the command ran (the repository root, for the project's
    own results), so an absolute path typed on one machine does not end up in a file read on another; a
    path outside ``root`` has no such form and is kept."""
    inside = relative_inside(path, os.getcwd() if root is None else root)
    return os.fsdecode(path) if inside is None else inside
