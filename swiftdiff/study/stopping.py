"""Stopping on SIGTERM or Ctrl-C at a safe point.

The signal handler only sets a flag; the training loop (each step) and the worker and launch loops
check it and raise KeyboardInterrupt from ordinary code. Raising from the handler itself can land
in a finaliser run by the garbage collector, where Python prints "Exception ignored" and carries
on: the signal would be lost. A second signal raises at once.
"""

import signal
import time

from swiftdiff.training.loop import Callback, TrainingRun

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopSignal:
    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, object] = {}

    def __enter__(self) -> "StopSignal":
        self._previous = {signum: signal.signal(signum, self._handle) for signum in SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _handle(self, signum: int, frame: object) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt

    def sleep(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.check()
            time.sleep(min(0.1, left))
        self.check()


class StopWhenAsked(Callback):
    def __init__(self, stop: StopSignal) -> None:
        self.stop = stop

    def on_step(self, run: TrainingRun) -> None:
        self.stop.check()
