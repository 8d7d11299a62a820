"""Entry point: `unroll` (and `python -m editor`).

With a subcommand it runs headless (see `editor.cli.commands`); otherwise it opens the
editor window on FILE.world, on a new world made from a panorama image, or on
the built-in demo world.
"""

from __future__ import annotations

import os
import sys

from .cli.commands import SUBCOMMANDS, run
from .base.terminal import noise_set_aside


def _smoke_test(out: str) -> int:
    from .qt.smoke import run_smoke_test  # the window: only the entry point reaches Qt
    return run_smoke_test(out)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if (argv and (argv[0] in SUBCOMMANDS or argv[0].startswith("-"))) or len(argv) > 1:
        with noise_set_aside():  # one line per error, not what C libraries print
            return run(argv, smoke_test=_smoke_test)  # (more than one argument: argparse
            # explains the mistake)
    if (sys.platform.startswith("linux") and not os.environ.get("QT_QPA_PLATFORM")
            and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY")):
        print("unroll: no display to open the editor on (no DISPLAY or WAYLAND_DISPLAY). "
              "Use the subcommands (unroll --help), or QT_QPA_PLATFORM=offscreen.",
              file=sys.stderr)
        return 1
    from .qt.qt_check import check
    problem = check()  # a system library Qt's platform plugin needs is missing
    if problem:
        print(problem, file=sys.stderr)
        return 1
    try:
        from .qt.app import run_editor
    except ImportError as exc:
        print(f"unroll: the editor window needs PySide6 ({exc})", file=sys.stderr)
        return 1
    return run_editor(argv[0] if argv else None)


if __name__ == "__main__":
    raise SystemExit(main())
