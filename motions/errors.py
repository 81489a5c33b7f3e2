"""The one exception type the motions package raises for malformed input (clip files, arguments)."""


class MotionError(ValueError):
    """A clip file or an argument is malformed; the message names the file (or argument) and the problem."""
