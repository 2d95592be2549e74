"""The one exception type that means "the user gave us bad input".

The CLI turns a :class:`UserError` into a single line on stderr and exit
code 2; anything else is a bug and keeps its traceback.
"""


class UserError(ValueError):
    """Bad input from the user (file, argument, config): a one-line message."""
