"""The one exception type users see: a one-line message, no traceback."""


class TinodeError(Exception):
    """A problem with the user's input or files, worded for the user.

    The CLI prints ``error: <message>`` and exits non-zero; library callers
    can catch it to tell bad input from bugs.
    """
