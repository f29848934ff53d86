"""What every command line of the project shares: Ctrl-C ends a command with one line and exit
status 130, and a file the system refuses (too long a name, no permission, a folder where a file
belongs) with one line naming it, never a traceback (the files it writes are written atomically,
so none is left half-written); counts are checked the same way everywhere."""

from __future__ import annotations

import functools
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
            main()
        except KeyboardInterrupt as stop:
            print(str(stop) or f"{sys.argv[0]}: interrupted", file=sys.stderr)
            raise SystemExit(INTERRUPTED) from None
        except OSError as err:
            if err.filename is None:  # not about a file the user named: a fault to see whole
                raise
            raise SystemExit(f"{err.filename}: {err.strerror or err}") from None
    return run


def one_line(text: str, limit: int = 240) -> str:
    """``text`` (a library's message, which may run over lines) as one line of at most ``limit``
    characters, for a refusal that quotes it."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 1] + "…"


def check_nonempty(config, *names: str) -> None:
    """Refuse (ValueError naming the setting) an empty list: a flag given with no values."""
    for name in names:
        if getattr(config, name) is not None and len(getattr(config, name)) == 0:
            raise ValueError(f"--{name.replace('_', '-')} is given no values; name at least one")


def check_counts(config, *names: str) -> None:
    """Refuse (ValueError naming the setting) a count below 1: each of ``names`` is an int, or a
    list of them (each checked), or None (not given)."""
    for name in names:
        value = getattr(config, name)
        for count in value if isinstance(value, list) else [value]:
            if count is not None and count < 1:
                raise ValueError(f"{type(config).__name__}.{name}={value}: must be >= 1")
