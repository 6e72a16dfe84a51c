"""The one exception type that biteask raises for bad input."""

from __future__ import annotations


class BiteaskInputError(ValueError):
    """Bad input: a file, line, field or option that is not what was expected.

    The message always names where the problem is (``where``) and what was
    expected, so the command line can print it as is and exit non-zero.
    """

    def __init__(self, where: str, problem: str) -> None:
        self.where = where
        self.problem = problem
        super().__init__(f"{where}: {problem}")
