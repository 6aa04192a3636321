"""Device faults by name, as the command line gives them (``NAME=VALUE``)."""
from __future__ import annotations

from dataclasses import fields
from typing import Any, Iterable, TypeVar

from dropfoot.errors import SettingsError

__all__ = ["parse_faults"]

T = TypeVar("T")


def parse_faults(cls: type[T], items: Iterable[str], device: str,
                 integers: Iterable[str] = ()) -> T:
    """The fault dataclass ``cls`` from ``NAME=VALUE`` items (``integers``: the fields read as
    whole numbers, the others as floats).

    Raises
    ------
    SettingsError
        For an unknown name (the message lists the known ones), a value that is not a number,
        or one the dataclass refuses.
    """
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    whole = set(integers)
    values: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in names:
            raise SettingsError(f"{device} fault {item!r}: expected NAME=VALUE with NAME one "
                                f"of {', '.join(names)}")
        try:
            values[name] = int(text) if name in whole else float(text)
        except ValueError:
            raise SettingsError(f"{device} fault {name}: {text!r} is not a number") from None
    try:
        return cls(**values)
    except ValueError as exc:
        raise SettingsError(f"{device} fault: {exc}") from None
