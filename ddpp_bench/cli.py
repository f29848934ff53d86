"""What every command line of the project shares: Ctrl-C ends a command with one line and exit
status 130, and a file the system refuses (too long a name, no permission, a folder where a file
belongs) with one line naming it, never a traceback (the files it writes are written atomically,
so none is left half-written); counts are checked the same way everywhere."""

from __future__ import annotations

import errno
import functools
import os
import re
import sys
from typing import Callable

INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command that Ctrl-C stopped


def command(main: Callable[[], None]) -> Callable[[], None]:
    """A CLI entry point that answers Ctrl-C with one line (the interrupt's own message where it
    has one, e.g. where a run stopped and how to resume it) and exit status 130, and an
    OSError about a named file with one line naming it."""
    @functools.wraps(main)
    def run() -> None:
        try:
            check_ascii_numbers(sys.argv[1:])
            main()
            sys.stdout.flush()  # here, where a full disk or a closed pipe is answered in one line
        except KeyboardInterrupt as stop:
            print(str(stop) or f"{sys.argv[0]}: interrupted", file=sys.stderr)
            raise SystemExit(INTERRUPTED) from None
        except OSError as err:
            if err.filename is None and err.errno in (errno.ENOSPC, errno.EPIPE):  # writing stdout
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second failure at exit
                raise SystemExit(f"{sys.argv[0]}: cannot write its output: {err.strerror}") from None
            if err.filename is None:  # not about a file the user named: a fault to see whole
                raise
            if err.errno in (errno.EEXIST, errno.ENOTDIR):  # making a folder where a file is
                raise SystemExit(f"{err.filename}: a file is in the way of a folder this command makes there "
                                 f"({err.strerror}); move it, or name another folder") from None
            raise SystemExit(f"{err.filename}: {err.strerror or err}") from None
        except MemoryError as err:  # an allocation no estimate foresaw (numpy's says how much it asked)
            raise SystemExit(f"{sys.argv[0]}: out of memory{f' ({one_line(err)})' if str(err) else ''}; "
                             "ask for fewer episodes, envs or runs at once") from None
        except RuntimeError as err:
            if not str(err).startswith("Symlink loop"):  # pathlib's, resolving a path the user named
                raise
            raise SystemExit(str(err)) from None
    return run


def check_ascii_numbers(args: list[str]) -> None:
    """Refuse a number written with other digits than 0-9: Python's int() reads '３' (and every
    script's digits) as 3, so a seed or a count would silently be another one."""
    for arg in args:
        if not arg.isascii() and re.fullmatch(r"[-+]?[\d.,_eE+-]*\d[\d.,_eE+-]*", arg):
            raise SystemExit(f"{sys.argv[0]}: {arg!r} is written with digits other than 0-9; write numbers "
                             "in ASCII digits")


def one_line(text: str, limit: int = 240) -> str:
    """``text`` (a library's message, which may run over lines) as one line of at most ``limit``
    characters, for a refusal that quotes it."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 1] + "…"


def check_values(config, *names: str) -> None:
    """Refuse (ValueError naming the setting) a list flag given no values, or a value twice (a
    grid would count its runs twice)."""
    for name in names:
        values = getattr(config, name)
        if values is not None and len(values) == 0:
            raise ValueError(f"--{name.replace('_', '-')} is given no values; name at least one")
        if values is not None and (twice := sorted({str(v) for v in values if values.count(v) > 1})):
            raise ValueError(f"--{name.replace('_', '-')} names {', '.join(twice)} more than once")


def check_counts(config, *names: str) -> None:
    """Refuse (ValueError naming the setting) a count below 1: each of ``names`` is an int, or a
    list of them (each checked), or None (not given)."""
    for name in names:
        value = getattr(config, name)
        for count in value if isinstance(value, list) else [value]:
            if count is not None and count < 1:
                raise ValueError(f"{type(config).__name__}.{name}={value}: must be >= 1")
