"""The project's own exceptions: anything a user can cause is a `SwiftDiffError`.

The CLI prints such an error as one line and exits with code 2; everything else is a bug and keeps
its traceback.
"""


class SwiftDiffError(Exception):
    """An error the user can fix: bad input, a missing file, a wrong setting."""


class DataError(SwiftDiffError):
    """A dataset file that is missing, unreadable or not in the expected layout."""
