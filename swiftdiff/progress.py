"""Progress the way the output wants it: tqdm's live bar where stderr is a terminal; elsewhere (a
file, a pipe, CI, a worker's log) plain timestamped lines, one every `LINE_EVERY_S` at most and one
at the end, so a log of a long run reads in a few lines instead of a refresh a second."""

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TextIO

from tqdm import tqdm

LINE_EVERY_S = 30.0


def progress_bar(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
             initial: int = 0, disable: bool = False, line_each_step: bool = False,
             **bar_options) -> "tqdm | ProgressLines":  # fmt: skip
    """A bar with tqdm's interface (update, set_postfix, n, total, close, iteration), or the same
    as lines where nobody watches a terminal (`line_each_step`: a line at every step made, for
    steps of minutes, such as a study's trials); `bar_options` go to tqdm alone."""
    if disable or sys.stderr.isatty():
        return tqdm(iterable, total=total, desc=desc, unit=unit, initial=initial, disable=disable, **bar_options)
    return ProgressLines(iterable, total=total, desc=desc, unit=unit, initial=initial, each_step=line_each_step)


def log_line(text: str, *, file: TextIO | None = None) -> None:
    """One line of a log nobody may be watching (a worker's, CI's): stamped with the time of day,
    flushed at once."""
    print(f"{time.strftime('%H:%M:%S')} {text}", file=file or sys.stdout, flush=True)


def close_bars() -> None:
    """Ends every live bar, so what is printed next (an error) starts on its own line."""
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()


class ProgressLines:
    def __init__(self, iterable: Iterable | None = None, *, total: int | None, desc: str, unit: str,
                 initial: int = 0, every: float = LINE_EVERY_S, each_step: bool = False) -> None:  # fmt: skip
        self.iterable, self.desc, self.unit, self.every, self.each_step = iterable, desc, unit, every, each_step
        self.total = len(iterable) if total is None and hasattr(iterable, "__len__") else total
        self.n = self.initial = initial
        self.postfix = ""
        self.started = self.printed = time.monotonic()
        self.closed = False

    def __iter__(self) -> Iterator:
        for item in self.iterable:
            yield item
            self.update()
        self.close()

    def __enter__(self) -> "ProgressLines":
        return self

    def __exit__(self, *_) -> None:
        self.close()

    def update(self, n: int = 1) -> None:
        self.n += n
        if (self.each_step and n > 0) or time.monotonic() - self.printed >= self.every:
            self._line()

    def set_postfix(self, **values: object) -> None:
        self.postfix = ", ".join(f"{name} {value}" for name, value in values.items())

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._line(done=True)

    def _line(self, done: bool = False) -> None:
        self.printed = now = time.monotonic()
        elapsed, made = now - self.started, self.n - self.initial
        count = f"{self.n}/{self.total}" if self.total is not None else f"{self.n}"
        parts = [f"{count} {self.unit}", f"{elapsed:.0f} s"]
        if not done and self.total and made > 0 and self.n < self.total:
            parts.append(f"about {elapsed / made * (self.total - self.n):.0f} s left")
        if self.postfix:
            parts.append(self.postfix)
        ended = "" if not done else "done, " if self.total is None or self.n >= self.total else "stopped, "
        log_line(f"{self.desc}: {ended}{', '.join(parts)}", file=sys.stderr)
