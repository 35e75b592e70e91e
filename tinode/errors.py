"""The one exception type users see: a one-line message, no traceback."""


class TinodeError(Exception):
    """A problem with the user's input or files, worded for the user.

    The CLI prints ``error: <message>`` and exits non-zero; library callers
    can catch it to tell bad input from bugs.
    """


class SettingError(TinodeError):
    """A bad value of one named setting, in the library's words: ``setting`` is the
    field or argument name (``width``, ``time_s``), ``message`` what is wrong with it.

    ``str()`` reads "setting: message"; the CLI names its own option instead.
    """

    def __init__(self, setting: str, message: str):
        super().__init__(f"{setting}: {message}")
        self.setting, self.message = setting, message
