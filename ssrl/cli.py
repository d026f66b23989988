"""The `ssrl` command: thin sub-commands (`ssrl.commands`) over the experiment layer, and the
one place that turns what went wrong into a message and an exit code."""

from __future__ import annotations

import argparse
import shlex
import signal
import sys
from collections.abc import Callable
from pathlib import Path

from ssrl import __version__
from ssrl.commands import (
    COMMANDS,
    EXTRAS,
    PASSTHROUGH,
    format_exp1_summary,
    install_hint,
    run_passthrough,
)
from ssrl.options import name_flags, options_of

__all__ = ["EXTRAS", "PASSTHROUGH", "build_parser", "format_exp1_summary", "main"]


def folder_message(e: OSError) -> str:
    """A file-versus-folder mix-up in words: which path is a file where a folder is needed (or
    the other way round), instead of errno text."""
    path = Path(e.filename) if e.filename else None
    if path is None:
        return str(e)
    if isinstance(e, IsADirectoryError):
        return f"{path}: is a folder, not a file"
    for part in [*reversed(path.parents), path]:
        if str(part) not in ("", ".") and part.exists() and not part.is_dir():
            return f"{part}: is a file, not a folder"
    return f"{path}: is a file where a folder is needed"


def extra_message(e: ModuleNotFoundError) -> str | None:
    """What to install when `e` is an optional dependency's missing module."""
    top = (e.name or "").split(".")[0]
    if top not in EXTRAS:
        return None
    extra, what = EXTRAS[top]
    return f"this needs {what} (module {top!r} is not installed): {install_hint(extra)}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ssrl", description="Situation-Sensitive Reinforcement Learning on a shared cart."
    )
    parser.add_argument("--version", action="version", version=f"ssrl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def _flags_of(args: argparse.Namespace | None) -> Callable[[str], str]:
    """Rewrites a message's config field names (Exp1Config.trials_per_phase) as the flags the
    user typed (--trials-per-phase)."""
    if args is None:
        return lambda message: message
    more = {"run_exp1.workers": "--workers", "run_exp2.workers": "--workers"}
    aliases = getattr(args, "flag_aliases", None)
    if aliases is not None:
        more.update(aliases(args))
    return lambda message: name_flags(message, options_of(args), more)


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 done; 2 bad input (options, config or saved files, a file given for a
    folder); 1 the machine failed us (disk full, folder in use, a worker died, an optional
    dependency not installed); 128 + N stopped by signal N (130: Ctrl-C)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = None
    command = argv[0] if argv else ""
    try:
        if command in PASSTHROUGH:  # their own options, which argparse cannot forward
            return _run(lambda: run_passthrough(command, argv[1:]), command, argv, args)
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as e:  # -h, --version or an argparse error (already printed)
            return e.code if isinstance(e.code, int) else 2
        return _run(lambda: args.func(args), args.command, argv, args)
    finally:
        sys.stdout.flush()


def _run(call: Callable[[], int], command: str, argv: list[str], args) -> int:
    from ssrl.engine.parallel import WorkerDied
    from ssrl.engine.runlock import RunLockedError

    flags = _flags_of(args)
    say = lambda text: print(f"ssrl {command}: error: {text}", file=sys.stderr)  # noqa: E731
    try:
        return call()
    except SystemExit as e:  # a passthrough's argparse (-h, an error) or its own exit
        if isinstance(e.code, str):
            say(e.code)
            return 2
        return 0 if e.code is None else e.code
    except ModuleNotFoundError as e:
        hint = extra_message(e)
        if hint is None:
            raise
        say(hint)
        return 1
    except (FileExistsError, NotADirectoryError, IsADirectoryError) as e:
        say(folder_message(e) if e.filename else flags(str(e)))
        return 2
    except (ValueError, FileNotFoundError) as e:
        say(flags(str(e)))
        return 2
    except (RunLockedError, OSError, WorkerDied) as e:
        say(str(e))
        return 1
    except KeyboardInterrupt as e:
        return _interrupted(e, command, argv)


def _interrupted(e: KeyboardInterrupt, command: str, argv: list[str]) -> int:
    # RunInterrupted says what was saved and how to resume; a bare KeyboardInterrupt is a
    # second Ctrl-C (or one outside the trial loop): every file written is still whole.
    signum = getattr(e, "signum", signal.SIGINT)
    resumable = command in ("exp1", "exp2")
    if str(e):
        print(f"ssrl {command}: {e}", file=sys.stderr)
    else:
        hint = "; run the same command again to resume" if resumable else ""
        print(f"ssrl {command}: interrupted{hint}", file=sys.stderr)
    if resumable:
        # --fresh again would throw away what was just saved.
        cmd = " ".join(shlex.quote(a) for a in ["ssrl", *argv] if a != "--fresh")
        print(f"to resume: {cmd}", file=sys.stderr)
    return 128 + signum


if __name__ == "__main__":
    sys.exit(main())
