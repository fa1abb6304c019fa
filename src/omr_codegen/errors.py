"""Typed domain errors.

Every error carries the offending field, its value and what was expected, so the
CLI can print one line and exit with status 2 without a traceback.
"""

from __future__ import annotations


class OmrError(Exception):
    """Base class of the user-facing errors of omr_codegen."""

    def __init__(self, field: str, value: object, expected: str, where: str = ""):
        self.field = field
        self.value = value
        self.expected = expected
        self.where = where
        super().__init__(self.line())

    def line(self) -> str:
        """The one-line message the CLI prints."""
        place = f"{self.where}: " if self.where else ""
        return f"{place}{self.field} = {self.value!r}: expected {self.expected}"


class ConfigError(OmrError):
    """A robot, controller or scenario file (or a CLI option) is invalid."""


class ModelError(OmrError):
    """The model cannot be derived or evaluated for the given parameters."""


class PassivityError(OmrError):
    """A passivity property that the pipeline relies on does not hold."""


class UsageError(ConfigError):
    """A command-line usage mistake (unknown option, missing argument)."""

    def __init__(self, message: str, prog: str):
        self.message = message
        self.prog = prog
        super().__init__("option", message, "valid options")

    def line(self) -> str:
        return f"{self.message} (see '{self.prog} --help')"
