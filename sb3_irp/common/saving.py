"""Saving and loading models and replay buffers: crash-safe writes, compact buffers, one-line errors.

* :func:`save_model`: SB3's ``save`` into a temporary file, renamed onto ``<path>.zip`` when complete.
* :func:`read_model_data`: the ``data`` record of a saved model after an integrity check of the zip
  (every member's CRC); a truncated, corrupt or foreign file is an :class:`InputError` naming it.
* :func:`save_replay_buffer` / :func:`load_replay_buffer`: the buffer's filled rows only. A buffer of
  capacity ``N`` holding ``n`` transitions per env costs ``n / N`` of the full arrays on disk; on load the
  arrays get their full capacity again with ``np.zeros`` (pages the OS maps on first touch) and only the
  ``n`` filled rows are copied in, so the unused capacity is not resident until training writes it.
  Plain pickles of a whole SB3 ``ReplayBuffer`` (``model.save_replay_buffer`` of stock SB3) still load.
  Named extra buffers of the same model (IRP's rejected goals) travel in the same file.
* :class:`CrashSafeSaving`: the mixin that gives an algorithm these ``save`` / ``save_replay_buffer`` /
  ``load_replay_buffer`` (the zoo classes, IRP).
* :func:`without_run_folder`: a saved model without the TensorBoard folder of the run that trained it.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_irp.common.errors import InputError
from sb3_irp.common.io import atomic_write, load_pickle, save_pickle

#: ``format`` tag of a compact replay-buffer file
BUFFER_FORMAT = "sb3_irp.replay_buffer"
BUFFER_FORMAT_VERSION = 1


def _is_path(path: Any) -> bool:
    return isinstance(path, (str, bytes)) or hasattr(path, "__fspath__")


def _buffer_where(path: Any) -> str:
    """How errors and warnings name a replay-buffer file: its path, or ``replay buffer file`` for a file object."""
    return os.fsdecode(path) if _is_path(path) else "replay buffer file"


def model_zip_path(path: str | os.PathLike) -> Path:
    """The file SB3's ``save(path)`` writes: ``path`` with ``.zip`` appended when it has no suffix."""
    p = Path(os.fsdecode(path))
    return p if p.suffix else Path(f"{p}.zip")


def save_model(save: Callable[..., None], path: Any, *args: Any, **kwargs: Any) -> None:
    """Call SB3's ``save`` (``save(file, *args, **kwargs)``) on a temporary file, renamed onto the zip when done.

    A file object ``path`` is handed to ``save`` as it is.
    """
    if not _is_path(path):
        save(path, *args, **kwargs)
        return
    final = model_zip_path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(final, "wb") as f:
        save(f, *args, **kwargs)


def read_model_data(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON ``data`` record of a saved SB3 model at ``path`` (``.zip`` appended as SB3 does on load).

    Raises :class:`InputError` naming the file when it is missing, truncated (a cut zip has no central
    directory), corrupt (a member fails its CRC) or no SB3 model (no ``data`` member).
    """
    p = Path(os.fsdecode(path))
    if not p.is_file() and p.suffix != ".zip" and Path(f"{p}.zip").is_file():
        p = Path(f"{p}.zip")
    if not p.is_file():
        raise InputError(f"model file not found: {p}")
    try:
        with zipfile.ZipFile(p) as archive:
            bad = archive.testzip()
            if bad is not None:
                raise InputError(f"{p} is corrupt (member {bad!r} fails its CRC check): save the model again")
            raw = archive.read("data")
    except zipfile.BadZipFile as exc:
        raise InputError(f"{p} is truncated or not a saved model ({exc})") from None
    except KeyError:
        # a cut SB3 zip can still open: its last bytes may be the end of a nested zip (torch's .pth members are zips)
        raise InputError(f"{p} is truncated or not a saved Stable-Baselines3 model (no 'data' member)") from None
    except (OSError, EOFError) as exc:
        raise InputError(f"{p} cannot be read as a saved model ({type(exc).__name__}: {exc})") from None
    try:
        data = json.loads(raw)
    except ValueError as exc:
        raise InputError(f"{p} has a corrupt 'data' record ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{p} has a corrupt 'data' record (not a mapping)")
    return data


def without_run_folder(model_zip: bytes) -> bytes:
    """The saved SB3 model ``model_zip`` (a zip's bytes) with ``tensorboard_log`` in its ``data`` record set to
    null, every other member copied unchanged.

    SB3 saves the TensorBoard folder of the run that trained a model, a path of that machine; a model that is
    shared (committed, sent to another machine) should not carry it. ``load(..., tensorboard_log=...)`` sets
    it again for a run that continues training.
    """
    with zipfile.ZipFile(io.BytesIO(model_zip)) as src:
        data = json.loads(src.read("data"))
        if data.get("tensorboard_log") is None:
            return model_zip
        data["tensorboard_log"] = None
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w") as dst:
            for item in src.infolist():
                body = json.dumps(data, indent=4).encode() if item.filename == "data" else src.read(item)
                dst.writestr(item, body)
    return out.getvalue()


# --------------------------------------------------------------------------------------------- replay buffers
def _filled_rows(buffer: ReplayBuffer) -> int:
    return int(buffer.buffer_size if buffer.full else buffer.pos)


def _capacity_arrays(buffer: ReplayBuffer) -> list[str]:
    """Names of the buffer's per-row arrays (leading dimension ``buffer_size``) present in its ``__dict__``."""
    return [
        name
        for name, value in vars(buffer).items()
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == buffer.buffer_size
    ]


def _compact(buffer: ReplayBuffer) -> dict[str, Any]:
    """``{"class", "state", "rows", "trimmed"}`` of ``buffer``: its ``__dict__`` with each per-row array cut to
    the first ``rows`` rows (all of them once the buffer is full)."""
    rows = _filled_rows(buffer)
    trimmed = _capacity_arrays(buffer)
    state = dict(vars(buffer))
    for name in trimmed:
        state[name] = state[name][:rows]  # a view: pickle writes only these rows
    return {"class": type(buffer), "state": state, "rows": rows, "trimmed": trimmed}


def save_replay_buffer(
    buffer: ReplayBuffer,
    path: str | os.PathLike | io.BufferedIOBase,
    extras: Mapping[str, ReplayBuffer] | None = None,
) -> None:
    """Write the filled rows of ``buffer`` (and its bookkeeping) to ``path``, crash-safe.

    The file holds ``{"format", "version", "class", "state", "rows", "trimmed", "extras"}``: ``state`` is the
    buffer's ``__dict__`` with each per-row array cut to its first ``rows`` rows (all of them once the buffer
    is full); ``extras`` maps a name to another buffer of the same model stored the same way (IRP's side
    buffer of rejected goals), so that one file resumes all of a model's training data.
    """
    record = {"format": BUFFER_FORMAT, "version": BUFFER_FORMAT_VERSION, **_compact(buffer)}
    record["extras"] = {name: _compact(extra) for name, extra in (extras or {}).items()}
    if _is_path(path):
        save_pickle(path, record)
    else:
        import pickle

        pickle.dump(record, path, protocol=pickle.HIGHEST_PROTOCOL)


def _restore(record: dict[str, Any], where: str) -> ReplayBuffer:
    cls, state, rows = record["class"], dict(record["state"]), int(record["rows"])
    if not (isinstance(cls, type) and issubclass(cls, ReplayBuffer)):
        raise InputError(f"{where} holds a {cls!r}, not a replay buffer")
    capacity = int(state["buffer_size"])
    for name in record["trimmed"]:
        part = np.asarray(state[name])
        if part.shape[0] != rows:
            raise InputError(f"{where} is corrupt: array {name!r} has {part.shape[0]} rows, expected {rows}")
        full = np.zeros((capacity, *part.shape[1:]), dtype=part.dtype)  # not resident until written
        full[:rows] = part
        state[name] = full
    buffer = cls.__new__(cls)
    buffer.__dict__.update(state)
    return buffer


def read_replay_buffers(path: str | os.PathLike | io.BufferedIOBase) -> tuple[ReplayBuffer, dict[str, ReplayBuffer]]:
    """The buffer stored at ``path`` (compact file or a plain pickled SB3 buffer) and the named extra buffers
    stored with it (none in a plain pickle or a file written without them); one-line errors."""
    where = _buffer_where(path)
    if _is_path(path):
        obj = load_pickle(path, "replay buffer file")
    else:
        import pickle

        obj = pickle.load(path)
    if isinstance(obj, dict) and obj.get("format") == BUFFER_FORMAT:
        if obj.get("version") != BUFFER_FORMAT_VERSION:
            raise InputError(f"{where}: replay buffer format version {obj.get('version')!r} is not supported")
        extras = obj.get("extras") or {}
        return _restore(obj, where), {name: _restore(rec, f"{where} ({name})") for name, rec in extras.items()}
    if isinstance(obj, ReplayBuffer):
        return obj, {}
    raise InputError(f"{where} holds a {type(obj).__name__}, not a replay buffer")


def read_replay_buffer(path: str | os.PathLike | io.BufferedIOBase) -> ReplayBuffer:
    """The buffer stored at ``path`` (compact file or a plain pickled SB3 buffer), without its extras."""
    return read_replay_buffers(path)[0]


def load_replay_buffer(
    model: Any, path: str | os.PathLike | io.BufferedIOBase
) -> tuple[ReplayBuffer, dict[str, ReplayBuffer]]:
    """Read the buffer at ``path``, check that it fits ``model`` and make it the model's replay buffer.

    Returns the buffer and the extra buffers stored with it (:func:`save_replay_buffer`'s ``extras``), which
    the model restores itself (moved to its device here).

    Checks: the class is the model's ``replay_buffer_class`` (or a subclass; e.g. IRP needs a
    ``WorldReplayBuffer``, which a plain DDPG buffer is not), the observation and action shapes match, and
    the model's own ``_check_replay_buffer(buffer, where)`` when it has one (IRP: the world shapes).
    """
    where = _buffer_where(path)
    buffer, extras = read_replay_buffers(path)
    expected = getattr(model, "replay_buffer_class", None) or ReplayBuffer
    if not isinstance(buffer, expected):
        raise InputError(
            f"{where} holds a {type(buffer).__name__}, but {type(model).__name__} needs a {expected.__name__} "
            "(the buffer was saved by another algorithm)"
        )
    for name, space in (("observation", model.observation_space), ("action", model.action_space)):
        saved = getattr(buffer, f"{name}_space", None)
        if saved is not None and space is not None and tuple(saved.shape) != tuple(space.shape):
            raise InputError(
                f"{where}: the buffer's {name} shape {tuple(saved.shape)} is not the model's {tuple(space.shape)}"
            )
    n_envs = getattr(model, "n_envs", None)
    if n_envs is not None and getattr(model, "env", None) is not None and int(buffer.n_envs) != int(n_envs):
        raise InputError(f"{where} was filled by {buffer.n_envs} envs, the model runs {n_envs}: resume with the same n_envs")
    check = getattr(model, "_check_replay_buffer", None)
    if check is not None:
        check(buffer, where)
    if not hasattr(buffer, "handle_timeout_termination"):  # SB3 < 2.1 buffers, as SB3 does
        buffer.handle_timeout_termination = False
        buffer.timeouts = np.zeros_like(buffer.dones)
    buffer.device = model.device
    model.replay_buffer = buffer
    for extra in extras.values():
        extra.device = model.device
    return buffer, extras


class CrashSafeSaving:
    """Mixin for SB3 off-policy algorithms: crash-safe ``save``, compact ``save_replay_buffer`` /
    ``load_replay_buffer`` (the functions above); put it before the SB3 algorithm in the bases.

    A subclass that keeps training data beside its replay buffer names it in :meth:`_replay_extras` and takes
    it back in :meth:`_restore_replay_extras`; both buffers then travel in one file.
    """

    replay_buffer: ReplayBuffer | None

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """SB3's ``save``, written to a temporary file and renamed onto ``<path>.zip`` when complete."""
        save_model(super().save, path, exclude=exclude, include=include)  # type: ignore[misc]

    def save_replay_buffer(self, path: Any) -> None:
        """The filled rows of the buffer (and of :meth:`_replay_extras`) only, crash-safe."""
        assert self.replay_buffer is not None, "The replay buffer is not defined"
        save_replay_buffer(self.replay_buffer, path, extras=self._replay_extras())

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """A buffer of :meth:`save_replay_buffer` (or SB3's plain pickle), checked against this model
        (one-line :class:`InputError` otherwise; ``truncate_last_traj`` is for SB3's HER only)."""
        _, extras = load_replay_buffer(self, path)
        self._restore_replay_extras(extras, _buffer_where(path))

    def _replay_extras(self) -> dict[str, ReplayBuffer]:
        """Buffers saved with the replay buffer, by name (none here)."""
        return {}

    def _restore_replay_extras(self, extras: dict[str, ReplayBuffer], where: str) -> None:
        """Take back the buffers :meth:`_replay_extras` saved (``where`` names the file in errors)."""
