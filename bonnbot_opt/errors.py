"""Error types shared by the whole project.

Every error caused by bad input is a ``ValueError`` subclass whose text is one line that names
the field and the rule it breaks (DESIGN §3); the CLI prints that line and exits with code 2.
"""

from __future__ import annotations


class BonnbotError(Exception):
    """Base class of every error this project raises on purpose."""


class InvalidInputError(BonnbotError, ValueError):
    """Input data breaks a rule: ``field: rule``.

    ``field`` is a dotted path such as ``weeds[3].x`` or ``axis.a_max``.
    """

    def __init__(self, field: str, rule: str) -> None:
        self.field = field
        self.rule = rule
        super().__init__(f"{field}: {rule}" if field else rule)


class SolverLimitError(BonnbotError, ValueError):
    """A solver was asked for an instance larger than it supports (e.g. ``brute`` with n > 10)."""


class SolverError(BonnbotError, RuntimeError):
    """A back-end failed on an instance it should have solved (a bug or a broken install)."""
