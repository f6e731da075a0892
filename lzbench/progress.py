"""Progress bars: one place decides whether a bar is drawn.

A bar is drawn only when the caller wants one (no `--no-progress`) and stderr is a terminal, so a
log file or CI output never gets tqdm's cursor codes. LZBENCH_PROGRESS=1 forces bars on (e.g. under
`script`), LZBENCH_PROGRESS=0 forces them off.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import Any, TypeVar

T = TypeVar("T")


def progress_enabled(wanted: bool = True) -> bool:
    """Whether a bar should be drawn for a caller that `wanted` one."""
    forced = os.environ.get("LZBENCH_PROGRESS", "").strip().lower()
    if forced in ("0", "false", "no", "off"):
        return False
    if not wanted:
        return False
    if forced in ("1", "true", "yes", "on"):
        return True
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


def progress_bar(iterable: Iterable[T] | None = None, *, enabled: bool = True, **kwargs: Any) -> Any:
    """A tqdm bar on stderr (kwargs as tqdm's: total, desc, unit, leave, initial), or a silent one."""
    from tqdm import tqdm

    kwargs.setdefault("file", sys.stderr)
    kwargs.setdefault("dynamic_ncols", True)
    return tqdm(iterable, disable=not progress_enabled(enabled), **kwargs)


def progress_write(message: str) -> None:
    """Print a log line without breaking a bar that is being drawn."""
    from tqdm import tqdm

    tqdm.write(message, file=sys.stderr)
