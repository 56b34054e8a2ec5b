"""User-facing errors. Anything raised as ``InputError`` is a user mistake: the CLI prints its message
on one line and exits 2, operators ``self.report`` it. Everything else is an internal error."""


class InputError(ValueError):
    """Bad input from the user: the message names the object, file or field and what is wrong."""


class LimitError(InputError):
    """The job would exceed a configured limit (elements, memory); the message names the setting."""


class Cancelled(Exception):
    """Raised by a progress callback to stop a long computation cooperatively."""


MESSAGE_LIMIT = 600  # characters of one message line; longer ones (a pasted value) are cut with "…"


def one_line(text: str, limit: int = MESSAGE_LIMIT) -> str:
    """``text`` safe to print as one line: line breaks, other control characters and terminal escape
    codes are shown escaped (``\\n``, ``\\x1b``, ...) so a name read from the user can neither split a
    message nor forge another line or colour the terminal; cut at ``limit`` characters."""
    out = "".join(c if c.isprintable() or c == " " else c.encode("unicode_escape").decode("ascii")
                  for c in str(text))
    return out if len(out) <= limit else out[: limit - 1] + "…"
