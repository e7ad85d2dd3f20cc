"""The error type of bad user input (a wrong argument, a truncated or foreign file)."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: a wrong argument value, or a file that is truncated or of another kind.

    The message is one line that names the input. The command-line wrappers print it as
    ``<prog>: error: <message>`` and exit with status 2; a ``ValueError`` for API callers.
    """
