"""The command line's errors: what a user can cause is one line on stderr and exit status 2."""

from __future__ import annotations

from studyutils.io.registry import DataError


class UserError(Exception):
    """An error of the command's input or options: one line on stderr, exit status 2."""


# what a user can cause: bad or missing files, wrong shapes or values, unwritable outputs
USER_ERRORS = (UserError, ValueError, OSError, EOFError, DataError)


def one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if isinstance(err, (UserError, ValueError)) else f"{text} ({type(err).__name__})"
