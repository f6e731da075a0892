"""The `lzbench` command. Thin: parses arguments, then calls one module per sub-command.

Each module in `lzbench.commands` has a docstring (its help), `add_arguments(parser)` and
`run(args) -> int`. Modules import heavy packages (torch, open3d) inside `run`, so `--help` is fast.

One error path: whatever a command raises reaches the user as one line on stderr, `lzbench: error: ...`,
and an exit code:

- 2, bad input: an `LzbenchError` (DataError, UnknownNameError, OptionError, OutputExistsError, ...),
  a bad argument (argparse's own message), or a file that does not exist (FileNotFoundError);
- 1, a failure while working: a `RuntimeFailure` (training diverged, ...), any other OSError
  (permission denied, a file where a folder should be, disk full), running out of memory;
- 130, interrupted (Ctrl-C).

An OSError's line names the file it concerns. `--debug` (or LZBENCH_DEBUG=1) re-raises instead, so
the traceback is shown; other exceptions are bugs and always show theirs.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import re
import sys
from pathlib import Path

import lzbench
from lzbench.errors import LzbenchError

DEBUG_HELP = "show the full traceback of an error (also LZBENCH_DEBUG=1)"

COMMANDS = {
    "methods": "lzbench.commands.listing",
    "datasets": "lzbench.commands.listing",
    "backends": "lzbench.commands.listing",
    "generate": "lzbench.commands.generate",
    "train": "lzbench.commands.train",
    "run": "lzbench.commands.run",
    "report": "lzbench.commands.report",
    "compare": "lzbench.commands.compare",
    "export": "lzbench.commands.export",
    "time": "lzbench.commands.time",
    "merge": "lzbench.commands.merge",
    "import": "lzbench.commands.importer",
    "prelabel": "lzbench.commands.prelabel",
    "sites": "lzbench.commands.sites",
    "predict": "lzbench.commands.predict",
    "checkpoints": "lzbench.commands.catalogue",
    "profile": "lzbench.commands.profile",
    "sweep": "lzbench.commands.sweep",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lzbench",
        description="Benchmark LiDAR landing-zone detectors: generate or import data, run methods, "
        "report the LZDM paper's tables, compare against a baseline.",
        epilog="Run 'lzbench COMMAND --help' for the options of one command.",
    )
    parser.add_argument("--debug", action="store_true", default=False, help=DEBUG_HELP)
    parser.add_argument("--version", action="version", version=f"lzbench {lzbench.__version__}")
    # also accepted after the command name; SUPPRESS keeps the top-level value when it is absent there
    debug = argparse.ArgumentParser(add_help=False)
    debug.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        doc = (module.__doc__ or "").strip()
        summary = getattr(module, "SUMMARY", {}).get(name) or first_sentence(doc) or name
        p = sub.add_parser(
            name,
            help=summary,
            description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
            parents=[debug],
        )
        adder = getattr(module, f"add_arguments_{name}", None) or module.add_arguments
        adder(p)
        p.set_defaults(_run=getattr(module, f"run_{name}", None) or module.run)
    return parser


# a sentence ends at . ! or ? followed by white space and a capital, a backquote or a digit
# (so "e.g. on a Jetson" and "report.md, ..." do not end one)
_SENTENCE_END = re.compile(r"(?<=[.!?])\s+(?=[A-Z`0-9])")


def first_sentence(doc: str) -> str:
    """The summary `lzbench --help` shows: the first sentence of the docstring's first paragraph,
    joined across line breaks (a docstring's first line may stop mid-sentence)."""
    paragraph = " ".join(doc.strip().split("\n\n", 1)[0].split())
    return _SENTENCE_END.split(paragraph, 1)[0] if paragraph else ""


def os_error_message(exc: OSError) -> str:
    """One line for an OSError: the file(s) it concerns first, then the system's reason."""
    reason = exc.strerror or (errno.errorcode.get(exc.errno, "") if exc.errno else "") or str(exc)
    if exc.errno == errno.ENOSPC:
        reason += " (free some space or choose another --out)"
    files = [_shown(os.fsdecode(f)) for f in (exc.filename, exc.filename2) if isinstance(f, str | bytes | os.PathLike)]
    if not files:  # e.g. a write() that hit a full disk: the system does not say which file
        return f"{reason} [{type(exc).__name__}]"
    if exc.errno in (errno.ENOTDIR, errno.EEXIST):
        # "Not a directory" / "File exists" on a path: say which part of it is a file in the way
        blocker = _file_in_the_way(files[0])
        if blocker is not None:
            reason += f" ({blocker} is a file, where a folder is needed)"
    return f"{' -> '.join(files)}: {reason} [{type(exc).__name__}]"


# lzbench.fsutil writes NAME through a hidden sibling (.NAME.XXXXXXXX.tmp, .NAME.tmp-PID-HEX): name NAME
_ATOMIC_TEMP = re.compile(r"^\.(?P<name>.+?)\.(?:[A-Za-z0-9_]{8}\.tmp|tmp-\d+-[0-9a-f]+)$")


def _shown(path: str) -> str:
    """The path to show: the file or folder being written rather than its temporary name."""
    parts = [(m["name"] if (m := _ATOMIC_TEMP.match(part)) else part) for part in Path(path).parts]
    shown = str(Path(*parts)) if parts else path
    return f"{shown} (while writing it)" if shown != path else path


def _file_in_the_way(path: str) -> str | None:
    """The path itself or its nearest existing parent, if that is not a folder."""
    p = Path(path)
    for candidate in (p, *p.parents):
        if candidate.exists() or candidate.is_symlink():
            return None if candidate.is_dir() else str(candidate)
    return None


def debug_requested(args: argparse.Namespace | None = None) -> bool:
    if args is not None and getattr(args, "debug", False):
        return True
    return os.environ.get("LZBENCH_DEBUG", "").strip().lower() not in ("", "0", "false", "no")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    debug = debug_requested(args)
    try:
        return int(args._run(args) or 0)
    except LzbenchError as exc:
        # before OSError: OutputExistsError is a FileExistsError too, and has its own message
        if debug:
            raise
        _say(str(exc))
        return int(exc.exit_code)
    except OSError as exc:
        if debug:
            raise
        _say(os_error_message(exc))
        # a missing file is what the user named (bad input); the rest is the environment failing
        return 2 if isinstance(exc, FileNotFoundError) else 1
    except MemoryError:
        if debug:
            raise
        _say("out of memory (run with --debug to see where)")
        return 1
    except KeyboardInterrupt:
        print("lzbench: interrupted; finished cells are kept, run again to resume", file=sys.stderr)
        return 130


def _say(message: str) -> None:
    # one line, whatever the message holds: a multi-line message would look like a traceback
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    print(f"lzbench: error: {'; '.join(lines)}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
