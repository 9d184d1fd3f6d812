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
    """The state became unphysical (NaN, negative density, lost mass).

    `replica` is the index of the (first) replica that tripped the guard when
    several run in one batch."""

    def __init__(self, message: str, replica: int | None = None) -> None:
        super().__init__(message)
        self.replica = replica

    def __reduce__(self):  # keep `replica` when sent between processes
        return (type(self), (str(self), self.replica))
