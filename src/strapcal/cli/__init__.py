"""The ``strapcal`` command line: a thin typer layer over :mod:`strapcal.api`.

Each submodule of this package defines ``register(app)`` adding its commands; they are imported
lazily here so that ``strapcal --help`` stays fast and heavy libraries (cvxpy, dask) load only for
the commands that need them.
"""

from __future__ import annotations

import importlib
import pkgutil

import typer

__all__ = ["app", "main"]

app = typer.Typer(
    name="strapcal",
    help=(
        "Declarative calibration pipeline for low-cost MEMS IMUs.\n\n"
        "Run inside a project (a folder with pipeline.yaml). Progress goes to stderr, "
        "machine-readable output (--json) to stdout."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"strapcal {version('strapcal')}")
        raise typer.Exit()


@app.callback()
def _root(
    show_version: bool = typer.Option(
        False,
        "--version",
        "-V",
        callback=_version,
        is_eager=True,
        help="Print the version and exit.",
    ),
) -> None:
    """Declarative calibration pipeline for low-cost MEMS IMUs."""


for _mod in sorted(m.name for m in pkgutil.iter_modules(__path__)):
    if not _mod.startswith("_"):
        importlib.import_module(f"{__name__}.{_mod}").register(app)


def main() -> None:
    """Console-script entry point."""
    app()
