"""Errors lzbench raises on bad input: one line, naming the file and the problem."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path


class LzbenchError(Exception):
    """Base class; the CLI prints these as one line and exits with `exit_code`.

    2 (the default) means bad input: the user can fix the command or the files it names.
    1 means the input was accepted and something failed while working on it (`RuntimeFailure`).
    """

    exit_code: int = 2


class DataError(LzbenchError, ValueError):
    """A file or array is malformed: truncated, mismatched counts, NaN/inf, missing poses."""

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


class UnknownNameError(LzbenchError, KeyError):
    """A method, dataset, backend, scale or vehicle name that is not registered."""

    def __init__(self, kind: str, name: str, known: list[str]):
        self.kind, self.name, self.known = kind, name, known
        super().__init__(f"unknown {kind} {name!r}; known {kind}s: {', '.join(known) or '(none)'}")

    def __str__(self) -> str:  # KeyError would add quotes around the message
        return self.args[0]


class OptionError(LzbenchError, ValueError):
    """A method option that is unknown or has a bad value, or a scale the method has no settings for.

    A ValueError too, since callers (`lzbench train`) have long caught bad options as ValueError.
    `allowed` holds what would have been accepted (option names, or values as Python literals).
    """

    def __init__(
        self, method: str, option: str, problem: str, allowed: Sequence[str] = (), allowed_label: str = "allowed"
    ):
        self.method, self.option, self.problem, self.allowed = method, option, problem, tuple(allowed)
        self.allowed_label = allowed_label
        message = f"{method}: option {option!r} {problem}"
        if self.allowed:
            message += f"; {allowed_label}: {', '.join(self.allowed)}"
        super().__init__(message)

    def __reduce__(self):  # picklable (worker processes), though __init__ does not take the message
        return type(self), (self.method, self.option, self.problem, self.allowed, self.allowed_label)


class OutputExistsError(LzbenchError, FileExistsError):
    """Refuse to overwrite earlier results without --force."""


class RuntimeFailure(LzbenchError):
    """The input passed its checks and the work still failed (training diverged, a backend crashed):
    exit code 1, like a failed cell, rather than 2 for bad input."""

    exit_code = 1


class TrainingDivergedError(RuntimeFailure, FloatingPointError):
    """The training loss became NaN or infinite.

    A FloatingPointError too, which the trainer raised before this class existed.
    """
