"""Progress and orientation for every long command: one helper shared by all of them.

* In a terminal (stderr is a tty) a counted stage is a tqdm bar with rate and ETA, an
  uncounted one (a synthesis, a compilation) a line when it starts and one when it ends.
* Anywhere else (log file, CI, notebook cell) a background ticker prints plain lines
  ``[  12.3 s] eabs reproduce: calibration 3/8 runs`` to stderr: one when a stage starts or
  ends and one at least every ``interval`` seconds while it runs (also during compilation or a
  solver call, when nothing is counted), so a silent wait never lasts longer than that.
* :func:`wrote` prints the last line of a command, ``wrote ...`` naming where each output went.

Usage::

    with command("reproduce"):
        with stage("gains synthesis"):
            ...
        with stage("scenarios", total=16, unit="run") as bar:
            for ...: bar.update()
    wrote(["out/fig5.png", "out/summary.json"])

The interval defaults to 5 s and can be set with ``EABS_PROGRESS_INTERVAL`` (seconds).
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from pathlib import Path
from typing import Iterable, Iterator

DEFAULT_INTERVAL_S = 5.0


def interval_s() -> float:
    """Seconds between two plain progress lines (``EABS_PROGRESS_INTERVAL``, default 5)."""
    try:
        value = float(os.environ.get("EABS_PROGRESS_INTERVAL", DEFAULT_INTERVAL_S))
    except ValueError:
        return DEFAULT_INTERVAL_S
    return value if value > 0 else DEFAULT_INTERVAL_S


def is_terminal(stream=None) -> bool:
    """True when ``stream`` (default stderr) is an interactive terminal."""
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class _Ticker:
    """Background thread printing the current status line every ``interval`` seconds."""

    def __init__(self, name: str, interval: float, stream, enabled: bool):
        self.name, self.interval, self.stream, self.enabled = name, interval, stream, enabled
        self.t0 = time.perf_counter()
        self.status = "starting"
        self.stage = None          # innermost open Stage (its status is shown)
        self.last_line = -float("inf")
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None

    def line(self, text: str) -> None:
        if not self.enabled:
            return
        with self._lock:
            now = time.perf_counter()
            self.last_line = now
            print(f"[{now - self.t0:7.1f} s] {self.name}: {text}", file=self.stream, flush=True)

    def set(self, status: str, announce: bool = False) -> None:
        self.status = status
        if announce:
            self.line(status)

    def _run(self) -> None:
        while not self._stop.wait(min(1.0, self.interval / 4)):
            if time.perf_counter() - self.last_line >= self.interval:
                self.line(self.status)

    def start(self) -> None:
        if self.enabled:
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


_CURRENT: list[_Ticker] = []


@contextlib.contextmanager
def command(name: str, enabled: bool = True, stream=None) -> Iterator[_Ticker]:
    """Progress context of one command: starts the plain-line ticker when not in a terminal."""
    stream = sys.stderr if stream is None else stream
    ticker = _Ticker(f"eabs {name}", interval_s(), stream, enabled and not is_terminal(stream))
    _CURRENT.append(ticker)
    ticker.start()
    try:
        yield ticker
    finally:
        ticker.stop()
        _CURRENT.remove(ticker)


class Stage:
    """One stage of a command: a tqdm bar in a terminal, ticker status lines elsewhere."""

    def __init__(self, desc: str, total: int | None, unit: str, enabled: bool):
        self.desc, self.total, self.unit, self.count = desc, total, unit, 0
        self.t0 = time.perf_counter()
        self.ticker = _CURRENT[-1] if _CURRENT else None
        self.bar = None
        self.announce = enabled and is_terminal() and total is None
        if enabled and is_terminal() and total is not None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit=unit, desc=desc, smoothing=0.1, dynamic_ncols=True)
        elif self.announce:      # an uncounted stage in a terminal: a start and an end line
            print(f"{desc} ...", file=sys.stderr, flush=True)
        elif enabled and self.ticker is None:   # library use outside a command
            self.ticker = _Ticker("eabs", interval_s(), sys.stderr, not is_terminal())
            self.ticker.start()
            self._own_ticker = True
        self._own = getattr(self, "_own_ticker", False)
        if not enabled:
            self.ticker = None
        self.parent = None
        if self.ticker is not None:
            self.parent, self.ticker.stage = self.ticker.stage, self
            self.ticker.set(self._status(), announce=True)

    def _status(self) -> str:
        elapsed = time.perf_counter() - self.t0
        if self.total is None:
            return f"{self.desc} (running)"
        text = f"{self.desc} {self.count}/{self.total} {self.unit}s"
        if self.count:
            rate = self.count / max(elapsed, 1e-9)
            eta = (self.total - self.count) / rate
            text += f" ({rate:.3g} {self.unit}s/s, about {eta:.0f} s left)"
        return text

    def update(self, n: int = 1) -> None:
        self.count += n
        if self.bar is not None:
            self.bar.update(n)
        if self.ticker is not None:
            self.ticker.set(self._status())

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.announce:
            print(f"{self.desc} done ({time.perf_counter() - self.t0:.1f} s)", file=sys.stderr,
                  flush=True)
        if self.ticker is not None:
            elapsed = time.perf_counter() - self.t0
            done = f"{self.count} {self.unit}s, " if self.total is not None else ""
            self.ticker.set(f"{self.desc} done ({done}{elapsed:.1f} s)", announce=True)
            self.ticker.stage = self.parent
            if self.parent is not None:   # back to the enclosing stage's status
                self.ticker.set(self.parent._status())
            if self._own:
                self.ticker.stop()


@contextlib.contextmanager
def stage(desc: str, total: int | None = None, unit: str = "step",
          enabled: bool = True) -> Iterator[Stage]:
    """A counted (``total``) or uncounted stage; see the module docstring."""
    s = Stage(desc, total, unit, enabled)
    try:
        yield s
    finally:
        s.close()


def status(text: str) -> None:
    """Set what the command's plain-line ticker repeats while nothing else is printed (the
    current phase of a command without counted stages)."""
    ticker = _CURRENT[-1] if _CURRENT else None
    if ticker is not None:
        ticker.set(text)


def note(text: str, enabled: bool = True) -> None:
    """One line of information on stderr (through the command's plain-line ticker, stamped
    with its clock, when there is one)."""
    if not enabled:
        return
    ticker = _CURRENT[-1] if _CURRENT else None
    if ticker is not None and ticker.enabled:
        ticker.line(text)
    else:
        print(text, file=sys.stderr, flush=True)


def wrote(paths: Iterable, stream=None) -> str:
    """Print (stdout) and return the last line of a command: ``wrote A, B, C``.

    Paths inside one directory are listed after it: ``wrote out/ (a.png, summary.json)``.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        text = "wrote nothing"
    else:
        parents = {p.parent for p in paths}
        if len(parents) == 1 and len(paths) > 1:
            parent = parents.pop()
            text = f"wrote {parent}/ ({', '.join(p.name for p in paths)})"
        else:
            text = "wrote " + ", ".join(str(p) for p in paths)
    print(text, file=sys.stdout if stream is None else stream, flush=True)
    return text
