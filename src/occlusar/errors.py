"""The one error type for expected failures: the CLI prints its message on one line and exits non-zero."""


class OcclusarError(Exception):
    """An expected failure (bad input, missing stage output); `str(err)` is the user-facing line."""

    exit_code = 2


class InputError(OcclusarError):
    """The user's input (a folder, a file, an option value) cannot be used."""


class StageFailed(OcclusarError):
    """A stage ran on valid input but could not produce its result (e.g. nothing registered)."""

    exit_code = 3
