"""The one exception type for errors a user can cause.

The CLI turns an :class:`RQError` into exit code 2 and a single line (``error: ...``);
anything else is a bug and keeps its traceback.
"""


class RQError(Exception):
    """A user-caused error: bad input, a missing file, an incompatible model, ..."""

    exit_code = 2
