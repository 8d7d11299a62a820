"""Text from data (ids, titles, a request line from the network) made safe to print on a
terminal (pure Python)."""

import unicodedata


def printable(text: str) -> str:
    """One line with no terminal control: control characters (ESC, BEL, NUL, newlines…)
    are shown as escapes, never sent to the terminal."""
    return "".join(c if unicodedata.category(c)[0] != "C" else repr(c)[1:-1] for c in text)
