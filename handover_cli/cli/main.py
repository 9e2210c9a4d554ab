"""The typer app and what every command shares: global options (`--version`, `--quiet`, `--debug`), `command()`
registration under a short name, long aliases and deprecated names (`retired()`: a name that is gone), and
the one error guard.

A user-caused error (HandoverError, or an OSError on a path) becomes one line on stderr and a non-zero
exit code; `--debug` shows the traceback instead.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Annotated

import typer
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from handover_cli import __version__
from handover_cli.errors import ConfigError, HandoverError, flag_of

# ctx.meta key: each option's text as the user typed it, by parameter name, for its error line (`Command`).
TYPED = "handover.typed"


class _Argument(TyperArgument):
    def display_type_rich(self, ctx) -> str | None:
        return None  # its metavar names it; typer would add the Python type (`<list[Path]>`)


class _Option(TyperOption):
    def process_value(self, ctx, value):
        # The text as typed: once converted, `1000001` is the float 1000001.0.
        if isinstance(value, str) and ctx.get_parameter_source(self.name).name == "COMMANDLINE":
            ctx.meta.setdefault(TYPED, {})[self.name] = value
        return super().process_value(ctx, value)


class _Flag(TyperOption):
    def display_type_rich(self, ctx) -> str | None:
        return None  # a flag takes no value; typer would show `<bool>`


class _Metavars:
    """Help that shows each value by its metavar only, never by typer's name for its Python type; each option
    keeps the text it was typed as (`_Option`)."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        for param in params:
            if isinstance(param, TyperArgument):
                param.__class__ = _Argument
            elif isinstance(param, TyperOption):
                param.__class__ = _Flag if param.is_flag or param.is_bool_flag else _Option
        return params


# The app's own flags, which go before the command: after it they would be an unknown option of the command.
APP_FLAGS = ("--quiet", "-q", "--debug")


class Command(_Metavars, TyperCommand):
    """A command under the one error guard: a user-caused error is one line on stderr and an exit code."""

    def parse_args(self, ctx, args):
        try:
            return super().parse_args(ctx, args)
        except Exception as err:  # typer's own copy of click's NoSuchOption: only its option_name is read
            flag = getattr(err, "option_name", None)
            if flag not in APP_FLAGS:
                raise
            typer.echo(f"error: {flag} is handover's own option: give it before the command (handover {flag} "
                       f"{ctx.command_path.partition(' ')[2]} ...)", err=True)  # fmt: skip
            raise typer.Exit(2) from None

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ConfigError as err:
            if _state["debug"]:
                raise
            fail(err.line(flag_of(err.field), ctx.meta.get(TYPED, {}).get(err.field)))
        except HandoverError as err:
            if _state["debug"]:
                raise
            for line in str(err).splitlines() or [type(err).__name__]:
                typer.echo(f"error: {line}", err=True)
            raise typer.Exit(err.exit_code) from None
        except OSError as err:
            if _state["debug"]:
                raise
            where = f"{err.filename}: " if err.filename else ""
            fail(f"{where}{err.strerror or err}; check the path and its permissions")
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None


class Group(_Metavars, TyperGroup):
    pass


app = typer.Typer(
    name="handover",
    help="Recognise when a person is offering an object to a robot, from single RGB images.",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    cls=Group,
)

_state = {"quiet": False, "debug": False}


def progress() -> bool:
    """The API's `progress` the command's `--quiet` gives."""
    return not _state["quiet"]


def fail(message: str, code: int = 1) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def command(
    name: str, *, aliases: tuple[str, ...] = (), deprecated: tuple[str, ...] = (), target: typer.Typer = app
) -> Callable:
    """Register one implementation under its short name, each long alias (help shows the alias) and each
    deprecated name (hidden: it runs the command after a one-line notice naming the command to use)."""

    def register(func: Callable) -> Callable:
        summary = (func.__doc__ or "").strip().splitlines()[0] if func.__doc__ else ""
        target.command(name, help=func.__doc__, cls=Command)(func)
        for alias in aliases:
            target.command(alias, help=f"Alias of [bold]{name}[/bold]. {summary}", cls=Command)(func)
        for old in deprecated:
            help_text = f"Deprecated name of [bold]{name}[/bold]. {summary}"
            target.command(old, help=help_text, hidden=True, cls=Command)(_renamed(func, old, name))
        return func

    return register


def _renamed(func: Callable, old: str, name: str) -> Callable:
    @functools.wraps(func)
    def run(*args, **kwargs):
        typer.echo(f"note: `handover {old}` is deprecated; use `handover {name}`", err=True)
        return func(*args, **kwargs)

    return run


def retired(name: str, instead: str, target: typer.Typer = app) -> None:
    """A command name that is gone: hidden, and any use of it (whatever follows) fails in one line saying what to
    run instead, so an old script stops rather than doing something else."""

    def gone() -> None:
        fail(f"`handover {name}` is gone; {instead}")

    settings = {"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []}
    target.command(name, hidden=True, cls=Command, context_settings=settings)(gone)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"handover {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars or notices on stderr.")] = False,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks for errors.")] = False,
) -> None:
    _state["quiet"] = quiet
    _state["debug"] = debug
