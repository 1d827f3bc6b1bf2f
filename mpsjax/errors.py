"""The package's exceptions, in a module of their own so that every layer can raise them
without importing the config or the drivers."""


class ConfigError(ValueError):
    """A bad setting: the one-line message names the key and the problem."""


class RolloutError(RuntimeError):
    """A rollout that cannot be used: unconverged pressure solve, non-finite values, or a
    neighbour list that kept overflowing."""


class SizeWarning(UserWarning):
    """A run that will be very long or write very many files (mpsjax.resources): it is allowed,
    but the one-line message gives the expected steps and files."""


class CheckpointWarning(UserWarning):
    """A checkpoint that could not be read and was skipped for an older one."""


class OutputError(OSError):
    """An output file (a snapshot, a plot) that could not be written: the one-line message names
    the file and the cause."""
