"""Checks of the constructor arguments SB3's off-policy algorithms take, with one-line errors naming them.

SB3 accepts several bad values silently (``buffer_size=0``, a buffer smaller than a batch, ``learning_rate``
given as a string) or fails far from the cause (``batch_size=-5`` at the first update). :func:`check_off_policy_args`
runs in the constructors of :class:`sb3_irp.IRP` and of the zoo algorithms, before SB3 builds anything;
:func:`check_batch_fits` when they start learning.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from sb3_irp.common.errors import InputError


def is_real(value: Any) -> bool:
    """A real number that is not a bool (``True`` is an ``int`` in Python) and not a string."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_positive_int(name: str, value: Any, minimum: int = 1) -> int:
    if not (isinstance(value, numbers.Integral) and not isinstance(value, bool)) or int(value) < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_count(name: str, value: Any) -> int:
    """A whole number ``>= 0`` (not a bool): how many of something, where none is allowed."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise InputError(f"{name} must be an int >= 0, got {value!r}")
    return int(value)


def check_choice(name: str, value: Any, choices: tuple) -> Any:
    """One of ``choices`` (a setting that names a variant: ``prediction``, ``rollout_dtype``, ...)."""
    if value not in choices:
        raise InputError(f"{name} must be one of {choices}, got {value!r}")
    return value


def check_positive(name: str, value: Any, unit: str = "") -> float:
    """A finite positive number (a weight, a scale; ``unit`` names it in the message, e.g. ``" of seconds"``);
    a string, a bool or ``None`` is refused."""
    if not is_real(value) or not math.isfinite(float(value)) or float(value) <= 0:
        raise InputError(f"{name} must be a finite positive number{unit}, got {value!r}")
    return float(value)


def check_seconds(name: str, value: Any) -> float:
    """A finite positive duration in seconds given as a number (``"3"`` or ``None`` is refused)."""
    return check_positive(name, value, " of seconds")


def check_batch_fits(buffer_size: int, batch_size: int) -> None:
    """Training samples batches of ``batch_size`` from at most ``buffer_size`` transitions: refuse a smaller buffer.

    Checked when learning starts, not in the constructor: a model built only to act (``buffer_size=1``, as
    ``evaluate`` and ``enjoy`` load them) never samples a batch.
    """
    if buffer_size < batch_size:
        raise InputError(
            f"buffer_size={buffer_size} is smaller than batch_size={batch_size}: every batch would repeat "
            "transitions; raise buffer_size or lower batch_size"
        )


def check_off_policy_args(**kwargs: Any) -> None:
    """Check the given subset of ``learning_rate, buffer_size, learning_starts, batch_size, tau, gamma,
    gradient_steps``; raise :class:`InputError` naming the first bad one."""
    lr = kwargs.get("learning_rate")
    if "learning_rate" in kwargs and not callable(lr):
        if not is_real(lr) or not math.isfinite(float(lr)) or float(lr) <= 0:
            raise InputError(f"learning_rate must be a positive number or a schedule (callable), got {lr!r}")
    if "buffer_size" in kwargs:
        check_positive_int("buffer_size", kwargs["buffer_size"])
    if "batch_size" in kwargs:
        check_positive_int("batch_size", kwargs["batch_size"])
    if "learning_starts" in kwargs:
        check_positive_int("learning_starts", kwargs["learning_starts"], minimum=0)
    if "tau" in kwargs and not (is_real(kwargs["tau"]) and 0.0 < float(kwargs["tau"]) <= 1.0):
        raise InputError(f"tau must be a number in (0, 1], got {kwargs['tau']!r}")
    if "gamma" in kwargs and not (is_real(kwargs["gamma"]) and 0.0 <= float(kwargs["gamma"]) <= 1.0):
        raise InputError(f"gamma must be a number in [0, 1], got {kwargs['gamma']!r}")
    if "gradient_steps" in kwargs:
        steps = kwargs["gradient_steps"]
        if not (isinstance(steps, numbers.Integral) and not isinstance(steps, bool)) or (steps < 1 and steps != -1):
            raise InputError(f"gradient_steps must be an integer >= 1 or -1, got {steps!r}")
