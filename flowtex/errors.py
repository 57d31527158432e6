"""The one exception type that reaches a user as a message rather than a traceback."""


class FlowtexError(Exception):
    """A problem with the user's input or environment, stated with its fix.

    The CLI prints ``str(error)`` on one line and exits with code 2; the Python API lets it
    propagate so a pipeline can catch it. The message names the problem and what to change.
    """
