"""The entry point :func:`main`: arguments checked, the command run, errors turned into exit statuses."""

from __future__ import annotations

import argparse
import errno
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from langqd.cli._parser import build_parser
from langqd.cli._stages import fail
from langqd.errors import ConfigError, InputError, LangQDError

__all__ = ["main"]


def _not_utf8(argv: Sequence[str]) -> str | None:
    """The message for the first argument that is not valid UTF-8 (None: every one is).

    Python passes the bytes of such an argument as lone surrogates (``surrogateescape``); every
    text argument (prompts, names, paths: they end up in UTF-8 files) is checked here, in one place.
    """
    for index, arg in enumerate(argv):
        try:
            arg.encode("utf-8")
        except UnicodeEncodeError:
            pass
        else:
            continue
        try:
            shown = arg.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
        except UnicodeEncodeError:  # a surrogate that no byte gave (passed from Python)
            shown = arg.encode("utf-8", "backslashreplace").decode("ascii")
        if arg.startswith("--") and "=" in arg:
            name, shown = f"the value of {arg.split('=', 1)[0]}", shown.split("=", 1)[1]
        elif index > 0 and argv[index - 1].startswith("-"):
            name = f"the value of {argv[index - 1]}"
        else:
            name = f"argument {index + 1}"
        return (
            f"{name} is not valid UTF-8 ('{shown}'); langqd reads text arguments (prompts, names, paths) "
            "as UTF-8: convert it (e.g. iconv -t utf-8) or set a UTF-8 locale in the terminal"
        )
    return None


#: errno of a failed write -> what to do about it (the path is named before).
_WRITE_ERRORS: dict[int, str] = {
    errno.ENOSPC: "the disk is full: free some space or choose another --out",
    errno.EDQUOT: "the disk quota is used up: free some space or choose another --out",
    errno.EFBIG: "the file is larger than allowed (ulimit -f): raise the limit or choose another --out",
    errno.EROFS: "the file system is read-only: choose another --out",
    errno.EACCES: "no permission: change the permissions or choose another --out",
    errno.EPERM: "not permitted: change the permissions or choose another --out",
    errno.ENOTDIR: "a part of the path is a file, not a folder: choose another --out",
    errno.EEXIST: "a file is in the way of a folder: choose another --out",
    errno.EISDIR: "the path is a folder: choose another --out",
    errno.ENAMETOOLONG: "the name is too long: choose another --out",
}
#: The temporary file of an atomic write (``langqd._core._io``): ``.NAME.XXXXXXXX.tmp`` beside NAME.
_TEMP_FILE = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]{8}\.tmp$")


def _os_error(exc: OSError, args: argparse.Namespace) -> str:
    """One line for an :class:`OSError`: the path, the system's reason and what to do."""
    reason = exc.strerror or str(exc)
    path: str | None = None
    if exc.filename is not None:
        found = Path(str(exc.filename))
        temp = _TEMP_FILE.match(found.name)
        path = str(found.with_name(temp["name"])) if temp else str(found)
    hint = _WRITE_ERRORS.get(exc.errno or 0)
    if hint is None:
        return f"cannot use {path}: {reason}" if path else reason
    if path is None and getattr(args, "out", None) is not None:  # a failed write() names no file
        path = str(args.out)
    resume = "; what was written is intact: run the same command with --resume to continue"
    return (
        f"cannot write {path or 'the output'}: {reason} \N{EM DASH} {hint}{resume if hasattr(args, 'resume') else ''}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``langqd`` command; returns the exit status (2 for bad arguments or configuration).

    Every text argument must be valid UTF-8 (exit 2 otherwise). An :class:`OSError` (a full disk, a
    read-only or non-folder ``--out``, a file over ``ulimit -f``) is one line naming the path and
    what to do, with exit status 1; the atomic writes leave a resumable run.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    problem = _not_utf8(argv)
    if problem is not None:
        return fail(problem, 2)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, InputError) as exc:
        return fail(str(exc), 2)
    except LangQDError as exc:
        return fail(str(exc), 1)
    except OSError as exc:
        return fail(_os_error(exc, args), 1)
    except KeyboardInterrupt:
        print("\ninterrupted: run again with --resume to continue", file=sys.stderr)
        return 130
