"""Errors that are the user's to fix (bad input), as opposed to bugs.

The CLI turns a `UserError` into a one-line message and exit code 2; anything
else is a bug and keeps its traceback.
"""


class UserError(Exception):
    """A problem with the user's input or environment, explained in one line."""


class ParameterError(UserError, ValueError):
    """A run parameter that is out of range, of the wrong type, or unknown."""


class BackendError(UserError, RuntimeError):
    """The requested Taichi arch cannot run on this machine."""


class SimulationGuardError(RuntimeError):
    """The state became unphysical (NaN, negative density, lost mass)."""
