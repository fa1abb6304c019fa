"""Typed domain errors, and the exit status each maps to.

Every error carries what the CLI needs to print one line without a traceback:
the offending field, its value and what was expected (or, for a failure of a
tool the pipeline drives, what failed and its own message).

Exit statuses (one convention for every verb, documented in docs/exit-statuses.md):
0 success (the certificate holds), 1 a certificate check fails, 2 bad input
(a file, key, value or option, or a path that cannot be read or written),
3 a tool the pipeline drives failed (the C compiler, an FMU during co-simulation).
"""

from __future__ import annotations

__all__ = ["OmrError", "ConfigError", "ModelError", "CertificateError", "DesignError", "BuildError", "FmuError",
           "UsageError"]


class OmrError(Exception):
    """Base class of the user-facing errors of omr_codegen."""

    exit_status = 2

    def __init__(self, field: str, value: object, expected: str, where: str = ""):
        from decimal import Decimal

        self.field = field
        # a decimal read exactly from a robot file is shown as the number it is
        self.value = (float(value) if value.is_finite() else str(value)) if isinstance(value, Decimal) else value
        self.expected = expected
        self.where = where
        super().__init__(self.line())

    def line(self) -> str:
        """The one-line message the CLI prints."""
        place = f"{self.where}: " if self.where else ""
        return f"{place}{self.field} = {self.value!r}: expected {self.expected}"


class ConfigError(OmrError):
    """A robot, controller, scenario or study file, a CLI option, or an output path is invalid."""


class ModelError(OmrError):
    """The model cannot be derived or evaluated for the given parameters."""


class CertificateError(OmrError):
    """A stage was asked to emit output for inputs whose certificate fails."""

    exit_status = 1

    def __init__(self, failing: list[str], override: str = "--allow-uncertified"):
        self.failing = list(failing)
        self.override = override
        super().__init__("certificate", ", ".join(failing), "every check to hold")

    def line(self) -> str:
        return (f"certificate fails ({len(self.failing)} check{'s' if len(self.failing) != 1 else ''}: "
                f"{'; '.join(self.failing)}); nothing written. See `omr-codegen verify`; {self.override} "
                "emits anyway, for experiments")


class DesignError(OmrError):
    """``gains --design`` found no gains whose closed loop passes the certificate's gate."""

    exit_status = 1

    def __init__(self, message: str):
        self.message = message
        super().__init__("design", message, "a closed loop that passes the gate")

    def line(self) -> str:
        return f"{self.message}; nothing written"


class BuildError(OmrError):
    """A compiler (or another build tool) failed on generated sources."""

    exit_status = 3

    def __init__(self, tool: str, what: str, message: str):
        self.tool, self.what, self.message = tool, what, message
        super().__init__(tool, what, "a clean build")

    @classmethod
    def from_output(cls, tool: str, what: str, stderr: str, returncode: int) -> "BuildError":
        """The error of a failed run: the tool's first line that says "error" (else its
        first line, else the exit status)."""
        lines = [line for line in stderr.splitlines() if "error" in line] or stderr.splitlines()
        return cls(tool, what, lines[0].strip() if lines else f"exit status {returncode}")

    def line(self) -> str:
        return f"{self.tool} failed on {self.what}: {self.message}"


class FmuError(OmrError):
    """An FMU returned an error during co-simulation."""

    exit_status = 3

    def __init__(self, fmu: str, time: float, call: str, message: str):
        self.fmu, self.time, self.call, self.message = fmu, time, call, message
        super().__init__(fmu, time, "a successful co-simulation")

    def line(self) -> str:
        return f"{self.fmu}: {self.call} failed at t = {self.time:.6g} s: {self.message}"


class UsageError(ConfigError):
    """A command-line usage mistake (unknown option, missing argument)."""

    def __init__(self, message: str, prog: str):
        self.message = message
        self.prog = prog
        super().__init__("option", message, "valid options")

    def line(self) -> str:
        return f"{self.message} (see '{self.prog} --help')"
