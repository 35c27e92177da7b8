"""The one error type that reaches the user as a single line and exit status 2.

It is defined here, in the analysis package, which imports nothing of the study, so that the
analysis raises the very error the study package raises (`commplan_study.errors` imports it).
"""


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
