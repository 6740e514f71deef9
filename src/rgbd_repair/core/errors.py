"""The one exception type users see: a message naming the file, the problem and the fix."""



class RgbdError(Exception):
    """A problem with the user's input or request, stated in one line.

    The command line prints ``error: <message>`` and exits with status 2; no traceback
    is shown unless ``--debug`` is given.
    """
