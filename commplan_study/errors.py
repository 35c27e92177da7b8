"""The one error type that reaches the user as a single line and exit status 2."""


class BadInput(Exception):
    """Bad input from the user: a file, field or argument that is not what was expected.

    The message must name the file (or field), the field and what was expected; the CLI prints
    it as one line and exits with status 2. Anything else escaping a command is a bug. A library
    function names the argument it was given as `field` (and the `value`, where that helps): the
    message then reads "seed: must be ..." and the CLI, which knows which flag set the field,
    prints "--seed: must be ..." instead (`describe`).
    """

    def __init__(self, message: str, *, field: str | None = None, value=None):
        super().__init__(message)
        self.message, self.field, self.value = message, field, value

    def describe(self, name: str | None) -> str:
        """The message with the field called `name` (None: the message alone)."""
        if name is None:
            return self.message
        head = name if self.value is None else f"{name} {self.value}"
        return f"{head}: {self.message}"

    def __str__(self) -> str:
        return self.describe(self.field)


def read_input(path, expected: str, n: int = -1) -> bytes:
    """The bytes (the first n, or all) of a file the user gave, or BadInput naming the file and
    what was `expected` there (e.g. "an MCAP trial log")."""
    try:
        with open(path, "rb") as f:
            return f.read(n)
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file (expected {expected})") from None
    except IsADirectoryError:
        raise BadInput(f"{path}: is a directory, expected {expected}") from None
    except OSError as exc:
        raise BadInput(f"{path}: cannot read ({exc.strerror})") from None


def require_extra(module: str, extra: str, what: str):
    """Import `module`, which only the optional `extra` installs, or BadInput saying which extra
    to install for `what` (checked before any work starts, so nothing is left half-done)."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise BadInput(f"{what} needs the optional '{extra}' extra: "
                       f"pip install 'commplan-study[{extra}]'") from None
