"""Errors lzbench raises on bad input: one line, naming the file and the problem."""

from __future__ import annotations

from pathlib import Path


class LzbenchError(Exception):
    """Base class; the CLI prints these as one line and exits non-zero."""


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


class OutputExistsError(LzbenchError, FileExistsError):
    """Refuse to overwrite earlier results without --force."""
