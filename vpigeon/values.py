"""Value rules shared by every validator: config keys, control commands, bundle.json, URL queries.

A rule is a small frozen object; ``rule(value)`` returns the value converted
(``int``, ``float``, ``str``, ``bool``, ``tuple``) or raises :class:`Invalid`
whose message completes the sentence "*key* must be ...", e.g. ``"a finite
number in [1, 1000]"``. Each caller wraps it in its own
:class:`vpigeon.errors.VPigeonError` subclass naming the file and key.
``rule.parse(text)`` does the same for a string (a URL query value).

Numbers are strict: ``true`` is not an integer, ``"5"`` is not a number,
NaN and infinities are never accepted, and an integer rule takes no floats.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any


class Invalid(ValueError):
    """A value broke its rule; ``str(exc)`` says what the value must be."""


def _bound(x: float) -> str:
    if x == 2**63:
        return "2**63"
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclasses.dataclass(frozen=True)
class Num:
    """A finite number (``integer=True``: an int) with optional bounds.

    ``lo``/``hi`` are inclusive unless ``lo_open``/``hi_open``; the text of
    the bounds is in base 10 whatever ``base`` the integer is parsed in.
    """

    lo: float | None = None
    hi: float | None = None
    integer: bool = False
    lo_open: bool = False
    hi_open: bool = False
    base: int = 10  # of an integer given as text (``parse``)

    @property
    def text(self) -> str:
        kind = ("an integer" if self.base == 10 else f"a base-{self.base} integer") if self.integer \
            else "a finite number"
        if self.lo is not None and self.hi is not None:
            return (f"{kind} in {'(' if self.lo_open else '['}{_bound(self.lo)}, "
                    f"{_bound(self.hi)}{')' if self.hi_open else ']'}")
        if self.lo is not None:
            return f"{kind} {'>' if self.lo_open else '>='} {_bound(self.lo)}"
        if self.hi is not None:
            return f"{kind} {'<' if self.hi_open else '<='} {_bound(self.hi)}"
        return kind

    def __call__(self, value: Any):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise Invalid(self.text)
        if self.integer and not isinstance(value, int):
            raise Invalid(self.text)
        if not self.integer and not math.isfinite(value):
            raise Invalid(self.text)
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            raise Invalid(self.text)
        if self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi):
            raise Invalid(self.text)
        return value if self.integer else float(value)

    def parse(self, text: str):
        try:
            value = int(text, self.base) if self.integer else float(text)
        except (TypeError, ValueError):
            raise Invalid(self.text) from None
        return self(value)


@dataclasses.dataclass(frozen=True)
class OneOf:
    """One of a fixed set of strings."""

    choices: tuple[str, ...]

    @property
    def text(self) -> str:
        return "one of " + ", ".join(self.choices)

    def __call__(self, value: Any) -> str:
        if not isinstance(value, str) or value not in self.choices:
            raise Invalid(self.text)
        return value

    parse = __call__


@dataclasses.dataclass(frozen=True)
class Text:
    """A string of at most ``max_len`` characters, without NUL (``non_empty``: at least one)."""

    max_len: int = 4096
    non_empty: bool = False

    @property
    def text(self) -> str:
        return f"a{' non-empty' if self.non_empty else ''} string of at most {self.max_len} characters"

    def __call__(self, value: Any) -> str:
        if (not isinstance(value, str) or len(value) > self.max_len or "\0" in value
                or (self.non_empty and not value)):
            raise Invalid(self.text)
        return value

    parse = __call__


@dataclasses.dataclass(frozen=True)
class Flag:
    """``true``/``false`` (``parse``: ``0``/``1``)."""

    text = "true or false"

    def __call__(self, value: Any) -> bool:
        if not isinstance(value, bool):
            raise Invalid(self.text)
        return value

    def parse(self, text: str) -> bool:
        if text not in ("0", "1"):
            raise Invalid("0 or 1")
        return text == "1"


@dataclasses.dataclass(frozen=True)
class Seq:
    """A list of ``n`` (to ``n_max``) values, each following ``item`` (returned as a tuple)."""

    item: Any
    n: int
    n_max: int | None = None

    @property
    def text(self) -> str:
        count = str(self.n) if self.n_max in (None, self.n) else f"{self.n} to {self.n_max}"
        return f"a list of {count} values, each {self.item.text}"

    def __call__(self, value: Any) -> tuple:
        if not isinstance(value, (list, tuple)) or not self.n <= len(value) <= (self.n_max or self.n):
            raise Invalid(self.text)
        try:
            return tuple(self.item(v) for v in value)
        except Invalid:
            raise Invalid(self.text) from None


@dataclasses.dataclass(frozen=True)
class Maybe:
    """``null``/``None`` or a value following ``rule``."""

    rule: Any

    @property
    def text(self) -> str:
        return f"null or {self.rule.text}"

    def __call__(self, value: Any):
        return None if value is None else self.rule(value)


@dataclasses.dataclass(frozen=True)
class Mapping:
    """A JSON object (a dict with string keys)."""

    text = "a JSON object"

    def __call__(self, value: Any) -> dict:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise Invalid(self.text)
        return value


@dataclasses.dataclass(frozen=True)
class Check:
    """Another rule plus a predicate on its result (``text`` says what the predicate wants)."""

    base: Any
    predicate: Any
    text: str

    def __call__(self, value: Any):
        out = self.base(value)
        if not self.predicate(out):
            raise Invalid(self.text)
        return out

    def parse(self, text: str):
        out = self.base.parse(text)
        if not self.predicate(out):
            raise Invalid(self.text)
        return out


def shown(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for error messages about untrusted input."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."
