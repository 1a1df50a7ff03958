"""``formation ARGS`` with every progress line shown from the first update on: the marker
a signal test waits for before it signals (``--ignore-sigterm`` first: a command deaf
to SIGTERM, to show that such a test fails)."""

from __future__ import annotations

import signal
import sys
from typing import Any

from supervisor.offline import progress


def _prompt(original: Any) -> Any:
    def init(self: progress.Progress, label: str, **options: Any) -> None:
        original(self, label, **{**options, "delay_s": 0.0, "interval_s": 0.05})
    return init


def main() -> int:
    progress.Progress.__init__ = _prompt(progress.Progress.__init__)  # type: ignore[method-assign]
    args = sys.argv[1:]
    deaf = bool(args) and args[0] == "--ignore-sigterm"
    if deaf:
        args = args[1:]
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal = lambda *_: None  # nothing may undo it
    from supervisor.cli import main as formation

    return formation(args)


if __name__ == "__main__":
    sys.exit(main())
