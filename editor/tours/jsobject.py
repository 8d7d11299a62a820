"""JavaScript object literals in tour pages: a scanner that skips strings and comments, and
json5 for the literal itself (comments, trailing commas, single quotes, unquoted keys;
NaN, Infinity and duplicate keys refused). Linear in its input."""

from __future__ import annotations

import math
import re

from .bundle import TourImportError


def _skip_string_or_comment(text: str, i: int) -> int:
    """If a string or comment starts at i, the index just past it; else i."""
    c = text[i]
    if c in "'\"`":
        j = i + 1
        while j < len(text):
            if text[j] == "\\":
                j += 2
                continue
            if text[j] == c:
                return j + 1
            j += 1
        raise TourImportError("unterminated string in the page's script")
    if text.startswith("//", i):
        j = text.find("\n", i)
        return len(text) if j < 0 else j
    if text.startswith("/*", i):
        j = text.find("*/", i + 2)
        if j < 0:
            raise TourImportError("unterminated comment in the page's script")
        return j + 2
    return i


def _code(text: str, i: int = 0):
    """Indices of code characters from i on: string literals and comments are skipped."""
    while i < len(text):
        j = _skip_string_or_comment(text, i)
        if j != i:
            i = j
            continue
        yield i
        i += 1


def scan(text: str, i: int, stop_at_comma: bool) -> int:
    """The index of the bracket that closes the one at i, or (stop_at_comma) of the
    first comma at depth 0, walking code only."""
    depth = 0
    for k in _code(text, i):
        c = text[k]
        if c in "{[(":
            depth += 1
        elif c in "}])":
            depth -= 1
            if depth == 0 and not stop_at_comma:
                return k
        elif c == "," and depth == 0 and stop_at_comma:
            return k
    raise TourImportError("unbalanced brackets in the page's script")


def balanced(text: str, start: int) -> str:
    """The bracketed expression starting at text[start] ('{' or '[')."""
    return text[start:scan(text, start, False) + 1]


def parse_js_object(literal: str, what: str):
    import json5

    def no_constant(value):
        raise TourImportError(f"{what}: {value} is not allowed")
    try:
        data = json5.loads(literal, parse_constant=no_constant,
                           object_pairs_hook=lambda pairs: _unique(pairs, what))
    except TourImportError:
        raise
    except Exception as exc:  # noqa: BLE001 — json5 raises ValueError subclasses and others
        raise TourImportError(f"{what}: not a readable object literal ({exc})") from None
    _reject_non_finite(data, what)
    return data


def _unique(pairs, what):
    """An object without duplicate keys (JSON parsers silently keep the last one)."""
    out = {}
    for key, value in pairs:
        if key in out:
            raise TourImportError(f"{what}: the key {key!r} appears twice in one object")
        out[key] = value
    return out


def _reject_non_finite(value, what):
    if isinstance(value, float) and not math.isfinite(value):
        raise TourImportError(f"{what}: NaN or Infinity is not allowed")
    if isinstance(value, dict):
        for v in value.values():
            _reject_non_finite(v, what)
    elif isinstance(value, list):
        for v in value:
            _reject_non_finite(v, what)


def code_matches(script: str, pattern: str):
    """Matches of `pattern` that start in code (not in a string literal or a comment)."""
    rx = re.compile(pattern)
    after = 0
    for k in _code(script):
        if k >= after:
            m = rx.match(script, k)
            if m:
                yield m
                after = m.end()
