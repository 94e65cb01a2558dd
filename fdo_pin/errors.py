"""The one exception type users see.

Every refusal of bad input raises :class:`FdoPinError` with a one-line message that
names the input and says what is wrong; the CLI prints it and exits with status 2.
"""


class FdoPinError(Exception):
    """Bad input, reported to the user as one line (CLI exit status 2)."""

    def __init__(self, source: object, problem: str) -> None:
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")
