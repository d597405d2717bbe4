"""The package's one exception type."""


class FlightTrainError(ValueError):
    """Bad input or a failed computation, with a message naming what, where and the fix.

    The command line prints the message without a traceback and exits with code 2.
    """
