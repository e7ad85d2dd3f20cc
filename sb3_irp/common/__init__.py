"""Small shared pieces: crash-safe file writes and the error type of bad user input."""

from sb3_irp.common.errors import InputError, PolicyDivergedError
from sb3_irp.common.io import atomic_write, load_pickle, save_pickle

__all__ = ["InputError", "PolicyDivergedError", "atomic_write", "load_pickle", "save_pickle"]
