"""The command-line tools' top-level error handler: one line for a user error, never a trace.

    if __name__ == "__main__":
        sys.exit(run_cli(main))

``run_cli`` takes ``--debug`` off the argument list (then errors raise with their traceback)
and maps the errors a user can cause (the project's own ``UserError`` and its subclasses,
and those its libraries raise for damaged or wrong files: npz/zip, orbax/tensorstore, JSON,
text encoding, the file system) to ``error: ...`` on stderr with exit code 2. A training run
that diverges exits 3; anything else is an internal error (a plain ``ValueError`` too, as
jax and numpy raise them): exit 1, with a one-line summary and the hint to rerun with
``--debug``.
"""

from __future__ import annotations

import json
import sys
import zipfile
from collections.abc import Callable

from kagt_jax.errors import DataError, TrainingDiverged, UserError, WeightsError, first_line

USER_ERRORS: tuple[type[BaseException], ...] = (
    UserError, FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError,
    PermissionError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeError, EOFError,
    MemoryError,
)


def describe(e: BaseException) -> tuple[str, int]:
    """``(message, exit code)`` for an exception escaping a CLI."""
    if isinstance(e, TrainingDiverged):
        return str(e), 3
    if isinstance(e, DataError):
        return str(e), 2
    if isinstance(e, WeightsError):
        return str(e), 2
    if isinstance(e, zipfile.BadZipFile):
        return f"not a readable .npz/zip file: {first_line(e)}", 2
    if isinstance(e, MemoryError):
        return "out of memory; use fewer --samples or a smaller batch", 2
    if isinstance(e, USER_ERRORS):
        msg = str(e).strip() if isinstance(e, UserError) else first_line(e)
        if isinstance(e, OSError) and getattr(e, "filename", None):
            msg = f"{e.filename}: {e.strerror or first_line(e)}"
        return msg, 2
    mod = type(e).__module__ or ""
    if "orbax" in mod or "tensorstore" in mod:
        return f"checkpoint cannot be read: {first_line(e)}", 2
    return (f"internal error ({type(e).__name__}: {first_line(e)}); rerun with --debug for "
            "the traceback and please report it"), 1


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr)


def run_cli(main: Callable[[list[str]], int], argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    import warnings

    with warnings.catch_warnings():  # restored on return: a caller's own handler survives
        if not debug:  # the project's warnings as one line each (data files, ...)
            warnings.showwarning = _show_warning
        return _run(main, argv, debug)


def _run(main: Callable[[list[str]], int], argv: list[str], debug: bool) -> int:
    try:
        return main(argv)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (``| head``): not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except SystemExit:
        raise
    except Exception as e:
        if debug:
            raise
        msg, code = describe(e)
        print(f"error: {msg}", file=sys.stderr)
        if code == 1:
            print("(--debug shows the traceback)", file=sys.stderr)
        return code
