"""SIGINT and SIGTERM during a mission: stop flying, still write every output, then exit 128 + signal.

``swarm run`` flies inside :class:`SignalGuard`. The first SIGINT (Ctrl-C) or SIGTERM (``kill``, a job
scheduler, a container stop) raises :class:`Interrupted` in the main thread, which ends the episode; once that
has happened, or once :meth:`SignalGuard.hold` is called (while the outputs are written), further signals are
only counted, so a second Ctrl-C cannot lose the summary. The CLI exits with ``128 + signum``: 130 for SIGINT,
143 for SIGTERM.
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType
from typing import Any

#: The signals a mission treats as "stop and write what you have".
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived; ``signum`` is the signal and ``exit_code`` is ``128 + signum``."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name


def exit_code(exc: BaseException) -> int:
    """128 + the signal of an :class:`Interrupted`, 130 for a plain :class:`KeyboardInterrupt`."""
    return exc.exit_code if isinstance(exc, Interrupted) else 128 + signal.SIGINT


class SignalGuard:
    """Context manager: the first stop signal raises :class:`Interrupted`, later ones are only counted.

    Outside the main thread (where Python cannot install handlers) it does nothing.
    """

    def __init__(self, signals: tuple[int, ...] = STOP_SIGNALS) -> None:
        self.signals = signals
        self.received: int | None = None
        self.count = 0
        self._raising = True
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> SignalGuard:
        if threading.current_thread() is threading.main_thread():
            for s in self.signals:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()

    def hold(self) -> None:
        """From now on signals are only counted (call before writing outputs)."""
        self._raising = False

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        if self._raising and self.received is None:
            self.received = signum
            raise Interrupted(signum)
        self.received = self.received or signum
        print(f"swarm: {signal.Signals(signum).name} received; finishing the outputs first", file=sys.stderr)

    def raise_if_received(self) -> None:
        """Raise :class:`Interrupted` for a signal that arrived while held."""
        if self.received is not None:
            raise Interrupted(self.received)
