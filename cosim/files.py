"""Writing a file so that a failure never leaves it half-written."""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator

__all__ = ["replaced_atomically"]


@contextlib.contextmanager
def replaced_atomically(target: Path | str) -> Iterator[Path]:
    """A staging path beside ``target`` (``.<name>.partial``) for the ``with`` block to write.

    When the block succeeds the staged file replaces ``target`` in one ``os.replace``; when it
    fails the staged file is removed and ``target`` is left as it was.
    """
    target = Path(target)
    staged = target.with_name(f".{target.name}.partial")
    try:
        yield staged
        os.replace(staged, target)
    except BaseException:
        staged.unlink(missing_ok=True)
        raise
