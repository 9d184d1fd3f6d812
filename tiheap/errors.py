"""Errors that are the user's to fix (bad input), as opposed to bugs.

The CLI turns a `UserError` into a one-line message and exit code 2; anything
else is a bug and keeps its traceback.
"""


class UserError(Exception):
    """A problem with the user's input or environment, explained in one line."""


class ParameterError(UserError, ValueError):
    """A run parameter that is out of range, of the wrong type, or unknown."""


class DeviceMemoryError(ParameterError):
    """A lattice (L and the replicas of a batch) whose Taichi fields cannot be
    allocated: more than the device's usable memory, or more elements in one
    field than Taichi's 32-bit indices reach (`tiheap.state.check_fits`)."""


class DataError(UserError, ValueError):
    """A file tiheap reads back (a run's series.csv, timing.csv, a checkpoint
    against its series) that is damaged, does not fit the run, or cannot be
    read; the message names the file (and the line, where there is one)."""


def read_failure(path, e: OSError) -> DataError:
    """The one-line `DataError` for an OSError met while reading `path`."""
    return DataError(f"cannot read {path}: {e.strerror or e}")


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
