"""Shared CLI helpers: one-line errors on stderr with a non-zero exit code.

:func:`fail` prints ``error: ...`` and exits. :func:`install` gives the ``strapcal`` group a class
that (a) reports usage errors (unknown option, bad option value, missing argument) as one
``error:`` line naming the command and pointing at its ``--help`` instead of a multi-line box,
(b) turns Ctrl-C into ``error: interrupted`` with exit code 130, and (c) lists the commands in
workflow order, grouped into panels.
"""

from __future__ import annotations

import re
import sys
from typing import TYPE_CHECKING, Any, NoReturn

import typer
from typer.core import TyperGroup

try:  # typer >= 0.20 ships its own copy of click
    from typer._click import exceptions as click_exceptions
except ImportError:  # pragma: no cover - older typer on plain click
    from click import exceptions as click_exceptions  # type: ignore[no-redef]

if TYPE_CHECKING:
    from pathlib import Path

__all__ = [
    "COMMAND_PANELS",
    "PROJECT_HELP",
    "check_lock",
    "fail",
    "help_text",
    "install",
    "one_line",
    "os_error",
]

#: Help panels of ``strapcal --help`` in workflow order; commands not named here come last.
COMMAND_PANELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "Project",
        ("init", "run", "status", "verify", "dag", "show", "stages", "gc", "params", "metrics"),
    ),
    ("Data", ("import", "units", "simulate", "protocols", "record", "emulate")),
    (
        "Calibration",
        ("calibrate", "noise", "apply", "export", "import-cal", "export-thermal", "sign"),
    ),
    ("Fleet", ("registry", "audit")),
)


_INTERRUPTED = 130
_INTERRUPT_MSG = "interrupted (Ctrl-C); finished results are kept, rerun the command to complete"


#: The ``--project``/``-C`` help of every command that works inside a project.
PROJECT_HELP = "Project folder (default: the current directory)."


def help_text(doc: str | None) -> str:
    """A docstring as ``--help`` text: the lines of each paragraph joined into one.

    Paragraphs of example command lines (``$ ...`` under a ``Label:`` line) keep their line
    breaks (the rich help keeps them as written).
    """
    import inspect

    out: list[str] = []
    for para in inspect.cleandoc(doc or "").split("\n\n"):
        lines = [ln.strip() for ln in para.splitlines() if ln.strip()]
        if lines and all(ln.startswith("$") or ln.endswith(":") for ln in lines):
            out.append("\n".join(lines))
        else:
            out.append(" ".join(lines))
    return plain_text("\n\n".join(out))


_RST_LITERAL = re.compile(r"``([^`]+)``")
_RST_ROLE = re.compile(r":(?:func|class|mod|meth|data|attr):`~?([^`]+)`")


def plain_text(text: str) -> str:
    """reStructuredText markup of a docstring (````literal````, ``:func:`x```) as plain text."""
    return _RST_ROLE.sub(r"\1", _RST_LITERAL.sub(r"\1", text))


#: Longest message :func:`one_line` returns; a longer one keeps its start (the location) and end.
#: Room for two absolute paths and a fix (a 428 KB message was the case to bound).
MAX_MESSAGE_CHARS = 500


def one_line(text: str, *, limit: int = MAX_MESSAGE_CHARS) -> str:
    """The first non-empty line of ``text`` (collapsed whitespace), for an ``error:`` line.

    A line longer than ``limit`` characters keeps its start (the file, field or value it names)
    and its end (what to do about it), joined by ``" [...] "``:

    >>> one_line("f.yaml:3:1: unknown key " + "x" * 1000 + "; remove it", limit=60)
    'f.yaml:3:1: unknown key xxxxxxxxxxx [...] xxxxxxx; remove it'
    """
    text = str(text)
    start = 0
    while True:  # the first non-blank line, without splitting a huge text into all its lines
        end = text.find("\n", start)
        line = text[start:] if end < 0 else text[start:end]
        if line.strip() or end < 0:
            break
        start = end + 1
    if len(line) > 4 * limit:  # collapse only the parts that can be kept
        line = line[: 2 * limit] + " " + line[-2 * limit :]
        long = True
    else:
        long = False
    line = " ".join(line.split())
    if len(line) <= limit and not long:
        return line
    marker = " [...] "
    keep = max(limit - len(marker), 0)
    head = keep * 2 // 3
    return line[:head].rstrip() + marker + line[len(line) - (keep - head) :].lstrip()


def fail(message: str, *, code: int = 2) -> NoReturn:
    """Print ``error: message`` (its first line) on stderr and exit with ``code``."""
    print(f"error: {one_line(message) or 'failed'}", file=sys.stderr)
    raise typer.Exit(code)


def os_error(exc: OSError, *, fallback: object = "") -> str:
    """One line for a file-system error: the path, the reason and what to do about it."""
    import errno

    path = exc.filename or fallback or "file"
    reason = exc.strerror or type(exc).__name__
    hint = {
        errno.EACCES: "check its permissions",
        errno.EPERM: "check its permissions",
        errno.EROFS: "the file system is read-only; use a writable location",
        errno.ENOSPC: "free some disk space and retry",
        errno.ENOENT: "check the path",
        errno.ENOTDIR: "check the path",
        errno.EISDIR: "give a file, not a directory",
    }.get(exc.errno or -1, "")
    return f"{path}: {reason}" + (f"; {hint}" if hint else "")


def check_lock(project: Path | None) -> None:
    """Refuse a corrupted pipeline.lock before any work (a run would otherwise compute first).

    The error names the file and the two ways out: restore it from git, or delete it so the
    next ``strapcal run`` rebuilds it from the cache.
    """
    from pathlib import Path

    from strapcal.errors import ConfigError
    from strapcal.pipeline.lockfile import LOCK_FILE
    from strapcal.pipeline.lockfile import check_lock as lock_check

    root = Path(".") if project is None else Path(project)
    path = root / LOCK_FILE
    if not (root / "pipeline.yaml").is_file():
        return
    fix = (
        f"restore it ('git checkout {LOCK_FILE}') or delete it and run 'strapcal run' to "
        "rebuild it from the cache"
    )
    try:
        lock_check(root)  # the engine's check; here with the path and the way out
    except ConfigError as exc:
        msg = str(exc)
        if msg.startswith(LOCK_FILE + ":"):
            msg = str(path) + msg[len(LOCK_FILE) :]
        fail(f"{msg}; {fix}")
    except OSError as exc:
        fail(os_error(exc, fallback=path))


def _command_path(exc: click_exceptions.ClickException) -> str:
    ctx = getattr(exc, "ctx", None)
    return ctx.command_path if ctx is not None else "strapcal"


def _bad_value(exc: BaseException) -> Any:
    """The offending input of a failed type coercion, when the cause records it."""
    cause = exc.__cause__
    errors = getattr(cause, "errors", None)
    if callable(errors):
        try:
            first = errors()[0]
        except Exception:  # noqa: BLE001 - best effort only
            return None
        return first.get("input") if isinstance(first, dict) else None
    return None


#: Metavars of the usual form by value type (GNU/click convention: upper case, no brackets).
_METAVARS = {"int": "N", "float": "X", "str": "TEXT", "path": "PATH", "Path": "PATH"}


def conventional_metavars(cmd: Any) -> None:
    """Give every parameter of ``cmd`` (and its subcommands) a metavar of the usual form: an
    argument its name in capitals (``FILE``), an option its value type (``N``, ``X``, ``TEXT``,
    ``PATH``), a flag none. Metavars a command sets itself are kept."""
    for sub in getattr(cmd, "commands", {}).values():
        conventional_metavars(sub)
    if getattr(cmd, "help", None):
        cmd.help = plain_text(cmd.help)
    # the help option is made (and cached) on first use: make it now, as a flag
    helper = cmd.get_help_option(typer.Context(cmd, help_option_names=["-h", "--help"]))
    if helper is not None:
        helper.metavar = ""
    for param in getattr(cmd, "params", ()):
        if getattr(param, "help", None):
            param.help = plain_text(param.help)
        if param.metavar is not None:
            continue
        if param.param_type_name == "argument":
            param.metavar = param.name.upper()
        elif getattr(param, "is_flag", False) or getattr(param, "is_bool_flag", False):
            param.metavar = ""
        else:
            try:
                bare = param.bare_type()
            except (AttributeError, AssertionError, TypeError):
                continue
            bare = bare.removeprefix("list[").removesuffix("]")
            param.metavar = _METAVARS.get(bare, bare.upper())


class StrapcalGroup(TyperGroup):
    """The top-level group: workflow-ordered help and one-line usage errors."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        order = [name for _, names in COMMAND_PANELS for name in names]
        rank = {name: i for i, name in enumerate(order)}
        panel = {name: title for title, names in COMMAND_PANELS for name in names}
        self.commands = dict(
            sorted(self.commands.items(), key=lambda kv: (rank.get(kv[0], len(order)), kv[0]))
        )
        for name, cmd in self.commands.items():
            cmd.rich_help_panel = panel.get(name, "Other")  # type: ignore[attr-defined]
        conventional_metavars(self)

    def main(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102
        kwargs["standalone_mode"] = False
        kwargs.setdefault("prog_name", "strapcal")
        try:
            rv = super().main(*args, **kwargs)
        except click_exceptions.NoArgsIsHelpError as exc:
            # a bare group (``strapcal params``) prints its help, as click does
            text = exc.ctx.get_help()  # rich help prints itself and returns ""
            if text:
                typer.echo(text, err=True)
            sys.exit(2)
        except click_exceptions.ClickException as exc:
            path = _command_path(exc)
            msg = one_line(exc.format_message()).rstrip(".")
            value = _bad_value(exc)
            if value is not None:
                msg = re.sub(
                    r"Input should be (?:a valid |an? )?([\w ]+?)(?:,.*)?$",
                    lambda m: f"{value!r} is not a valid {m.group(1)}",
                    msg,
                )
                if repr(value) not in msg:
                    msg += f" (got {value!r})"
            line = f"{path}: {msg} (see '{path} --help')"
            print(f"error: {one_line(line)}", file=sys.stderr)
            sys.exit(exc.exit_code)
        except OSError as exc:
            print(f"error: {one_line(os_error(exc))}", file=sys.stderr)
            sys.exit(1)
        except MemoryError as exc:
            detail = f" ({one_line(str(exc), limit=120)})" if str(exc) else ""
            print(
                f"error: out of memory{detail}; the input asks for more than this machine holds: "
                "check its sizes, sample rates, durations and counts",
                file=sys.stderr,
            )
            sys.exit(1)
        except Exception as exc:
            from strapcal.errors import FitError, StrapcalError

            if not isinstance(exc, StrapcalError):
                raise
            print(f"error: {one_line(str(exc)) or type(exc).__name__}", file=sys.stderr)
            sys.exit(1 if isinstance(exc, FitError) else 2)
        except (typer.Abort, KeyboardInterrupt):
            print(f"error: {_INTERRUPT_MSG}", file=sys.stderr)
            sys.exit(_INTERRUPTED)
        if rv == _INTERRUPTED:  # typer turns KeyboardInterrupt into exit code 130
            print(f"error: {_INTERRUPT_MSG}", file=sys.stderr)
        sys.exit(rv if isinstance(rv, int) else 0)


def install(app: typer.Typer) -> None:
    """Give ``app`` the :class:`StrapcalGroup` class (call from a module's ``register``)."""
    from typer.models import DefaultPlaceholder

    current = app.info.cls
    if current is None or isinstance(current, DefaultPlaceholder) or current is TyperGroup:
        app.info.cls = StrapcalGroup
