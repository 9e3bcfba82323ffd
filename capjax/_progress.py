"""A tiny progress display for long command-line runs (no dependency).

On a terminal it redraws one ``\\r`` line on a stream (stderr by default)::

  label   30000/100000  30.0%  12.3k states/s  ETA 0:00:05

Where the stream is not a terminal (a log file, a CI job, a notebook cell) it
writes the same text as whole lines instead, at most one every
``line_interval`` seconds and the last one always, so that a redirected run
still says how far it is without filling its log with redraws.
"""

from __future__ import annotations

import sys
import time
from typing import Optional, TextIO


def _si(x: float) -> str:
  """``12345.6 -> '12.3k'``: short rates for a one-line display."""
  for div, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
    if abs(x) >= div:
      return f"{x / div:.1f}{suffix}"
  return f"{x:.1f}"


def _hms(seconds: float) -> str:
  s = int(round(seconds))
  return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
  """Progress of ``total`` units of work, shown as a single redrawn line.

  Use as a context manager (the line is ended on exit)::

    with Progress(n, "label", unit="states") as bar:
      for chunk in chunks:
        ...
        bar.update(len(chunk))

  Args:
    total: the number of units to do (> 0).
    desc: a short label at the start of the line.
    unit: the name of a unit, for the rate.
    stream: where to draw; ``sys.stderr`` when ``None`` (looked up at
      construction, so pytest's capture is honoured).
    enabled: ``None`` (default): the redrawn bar if ``stream`` is a TTY,
      else whole lines; ``True``: the bar anyway (forced); ``False``: nothing.
    min_interval: redraw the bar at most this often [s] (the final state is
      always drawn), so that fast loops do not spend their time printing.
    line_interval: without a TTY, write a line at most this often [s] (the
      final state is always written).
    clock: the time source (for tests).
  """

  def __init__(self, total: int, desc: str = "", *, unit: str = "it", stream: Optional[TextIO] = None,
               enabled: Optional[bool] = None, min_interval: float = 0.1, line_interval: float = 1.0,
               clock=time.perf_counter):
    if total < 1:
      raise ValueError(f"total must be >= 1, got {total}")
    self.total, self.desc, self.unit = int(total), desc, unit
    self.stream = sys.stderr if stream is None else stream
    isatty = getattr(self.stream, "isatty", None)
    #: whole lines instead of a redrawn bar (``enabled=None`` on a stream that is no terminal)
    self.lines = enabled is None and not (isatty and isatty())
    self.enabled = True if enabled is None else enabled
    self.min_interval = line_interval if self.lines else min_interval
    self.clock = clock
    self.done = 0
    self._start = clock()
    self._first = None  # (time, done) of the first update
    self._last_draw = -float("inf")
    self._drawn = -1  # `done` when last drawn
    self._width = 0  # length of the last line drawn, to blank a shorter one

  def line(self) -> str:
    """The text of the progress line for the current state."""
    now = self.clock()
    elapsed = now - self._start
    # The rate (and the ETA) count from the first update on when there is one:
    # the first unit of work often includes a compilation, which would make
    # the ETA of a long run far too pessimistic.
    if self._first is not None and self.done > self._first[1]:
      t0, done0 = self._first
    else:
      t0, done0 = self._start, 0
    rate = (self.done - done0) / (now - t0) if now > t0 else 0.0
    if self.done >= self.total:
      eta = f"in {_hms(elapsed)}"
    elif rate > 0:
      eta = f"ETA {_hms((self.total - self.done) / rate)}"
    else:
      eta = "ETA ?"
    width = len(str(self.total))
    pct = 100.0 * self.done / self.total
    head = f"{self.desc} " if self.desc else ""
    return f"{head}{self.done:>{width}}/{self.total} {pct:5.1f}%  {_si(rate)} {self.unit}/s  {eta}"

  def update(self, n: int = 1) -> None:
    """Records ``n`` more units done and redraws if it is time to."""
    self.done = min(self.total, self.done + n)
    now = self.clock()
    if self._first is None:
      self._first = (now, self.done)
    if self.done >= self.total or now - self._last_draw >= self.min_interval:
      self._last_draw = now
      self._draw()

  def _draw(self) -> None:
    if not self.enabled:
      return
    text = self.line()
    if self.lines:
      self.stream.write(text + "\n")
      self.stream.flush()
      self._drawn = self.done
      return
    self.stream.write("\r" + text.ljust(self._width))
    self.stream.flush()
    self._width, self._drawn = len(text), self.done

  def close(self) -> None:
    """Draws the final state and ends the line."""
    if self.enabled and self.lines:
      if self._drawn != self.done:
        self._draw()
    elif self.enabled and self._width:
      if self._drawn != self.done:
        self._draw()
      self.stream.write("\n")
      self.stream.flush()
      self._width = 0

  def __enter__(self) -> "Progress":
    return self

  def __exit__(self, *exc) -> None:
    self.close()
