"""Small shared pieces: crash-safe file writes, the error type of bad user input, and (in
:mod:`sb3_irp.common.envs`, not imported here) the test envs."""

from sb3_irp.common.errors import InputError, PolicyDivergedError
from sb3_irp.common.io import atomic_write, load_pickle, save_pickle

__all__ = ["InputError", "PolicyDivergedError", "atomic_write", "load_pickle", "save_pickle"]
