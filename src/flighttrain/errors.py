"""The package's exception types."""


class FlightTrainError(ValueError):
    """Bad input or a failed computation, with a message naming what, where and the fix.

    The command line prints the message without a traceback and exits with code 2.
    """


class NotIdentified(Exception):
    """A fit finished, but some parameters ended at a bound (not identified by the data).

    The command line prints the message (which names the parameters and where the
    results were written) and exits with code 3; ``--allow-bounds`` accepts such a fit.
    """


class Interrupted(Exception):
    """The user interrupted a command (Ctrl-C); the message says what was kept.

    The command line prints the message and exits with code 130.
    """
