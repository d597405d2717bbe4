"""The typer application, its global options, and `main`: exceptions to one line and an
exit code."""

from __future__ import annotations

import typer
from typer.exceptions import TyperException

from ..errors import FlightTrainError, Interrupted, NotIdentified
from ..runtime import one_blas_thread
from .common import _error_line, console

app = typer.Typer(
    add_completion=False,
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    help="Differentiable simulator of balloon flight trains: simulate, fit, diagnose, report.",
)


def _version(value: bool):
    if value:
        from .. import __version__

        console.print(f"flighttrain {__version__}")
        raise typer.Exit()


@app.callback()
def _main_options(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="print the version and exit"),
):
    """Differentiable simulator of balloon flight trains: simulate, fit, diagnose, report."""


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app; one line on stderr and exit code 2 on bad input, 3 when a
    fit leaves parameters at a bound, 130 on Ctrl-C."""
    one_blas_thread()  # before numpy loads OpenBLAS
    try:
        rc = app(args=argv, standalone_mode=False)
    except FlightTrainError as exc:
        _error_line(str(exc))
        return 2
    except NotIdentified as exc:
        _error_line(str(exc))
        return 3
    except Interrupted as exc:
        _error_line(str(exc))
        return 130
    except (KeyboardInterrupt, typer.Abort):
        _error_line("interrupted; nothing written")
        return 130
    except typer.Exit as exc:
        return exc.exit_code
    except TyperException as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":
            console.print(exc.format_message())
            return 0
        _error_line(exc.format_message())
        return 2
    if rc == 130:  # typer turns a KeyboardInterrupt outside our handlers into 130
        _error_line("interrupted; nothing written")
    return rc if isinstance(rc, int) else 0

