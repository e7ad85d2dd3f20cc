"""The error type of bad user input (a wrong argument, a truncated or foreign file)."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: a wrong argument value, or a file that is truncated or of another kind.

    The message is one line that names the input. The command-line wrappers print it as
    ``<prog>: error: <message>`` and exit with status 2; a ``ValueError`` for API callers.
    """


class PolicyDivergedError(FloatingPointError):
    """The policy produced a non-finite action: its weights turned NaN/inf during training.

    Usually the learning rate is too high for the critic (or the critic diverged first); the command-line
    wrappers print it as one line and exit with status 1.
    """


def policy_nan_message(learning_rate: object) -> str:
    """The one-line explanation given when the policy's action is not finite."""
    return (
        "the policy produced NaN (its weights diverged during training); lower the learning rate "
        f"(now {learning_rate!r}, e.g. -params learning_rate:1e-4) or use clipped double Q (policy_kwargs n_critics=2)"
    )
