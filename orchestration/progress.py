"""Progress of runs, sweeps and analyses: one updating line with the rate and an ETA.

On a terminal the line is a tqdm bar redrawn in place (``label: 45%|####   | 270/600 s
simulated [00:10<00:12, 27.0 s/s]``). When the stream is not a terminal (CI, a log file, a
pipe) a redrawn line would leave carriage returns in the log, so the same text is written as a
plain line at 0, 25, 50, 75 and 100 % only (five lines at most). ``DPCOSIM_PROGRESS=0`` turns the
display off, ``=1`` forces the bar.
"""

import os
import sys
import time

#: plain-line checkpoints off a terminal, in % of the total
CHECKPOINTS = (0, 25, 50, 75, 100)
#: off a terminal, a changed note (``note``) is written at most this often [s]
NOTE_EVERY_S = 30.0


def _mode(stream):
    forced = os.environ.get("DPCOSIM_PROGRESS", "").strip().lower()
    if forced in ("0", "off", "no", "false"):
        return "off"
    if forced in ("1", "on", "yes", "true", "bar"):
        return "bar"
    return "bar" if getattr(stream, "isatty", lambda: False)() else "lines"


def _clock(seconds):
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """``n`` of ``total`` done, shown as one line (see the module docstring).

    Parameters
    ----------
    total : float
        The amount of work (runs, or simulated seconds).
    label : str
        Text before the bar.
    unit : str
        Unit of ``total`` (``"runs"``, ``"s simulated"``); the rate is shown per wall second.
    stream : file, optional
        Default ``sys.stderr``.
    """

    def __init__(self, total, label, unit="runs", stream=None, integer=True):
        self.total, self.label, self.unit = total, label, unit
        self.stream = stream or sys.stderr
        self.mode = _mode(self.stream)
        self.integer = integer
        self.n = 0
        self.failed = 0
        self.remark = ""
        self.t0 = self._last_line = time.perf_counter()
        self._next = 0          # index into CHECKPOINTS (lines mode)
        self._closed = False
        self._bar = None
        if self.mode == "bar":
            from tqdm import tqdm
            fmt = "{n:.0f}/{total:.0f}"
            self._bar = tqdm(total=total, desc=label, unit=unit.split()[0] if integer else "s", file=self.stream,
                             dynamic_ncols=True, leave=True, mininterval=0.2,
                             bar_format="{desc}: {percentage:3.0f}%|{bar}| " + fmt + f" {unit}"
                             + " [{elapsed}<{remaining}, {rate_fmt}]{postfix}")
        self._line()

    def update_to(self, n, failed=None):
        """Set the amount done to ``n`` (and the failed count, shown when non-zero)."""
        if failed is not None and failed != self.failed:
            self.failed = failed
            if self._bar is not None:
                self._bar.set_postfix_str(", ".join(x for x in (self.remark, f"{failed} failed") if x), refresh=False)
        if self._bar is not None:
            self._bar.update(n - self.n)
        self.n = n
        self._line()
        if n >= self.total:
            self.close()

    def note(self, text):
        """A remark shown after the counts (``12 runs``), kept until the next note. Off a terminal
        a changed remark is written as a line at most every ``NOTE_EVERY_S`` seconds, so that a
        long analysis whose counts move slowly still shows that it is alive."""
        changed = text != self.remark
        self.remark = text
        if self.mode == "lines" and changed and time.perf_counter() - self._last_line >= NOTE_EVERY_S:
            self._write()
        if self._bar is not None:
            self._bar.set_postfix_str(", ".join(x for x in (text, f"{self.failed} failed" if self.failed else "") if x))

    def _line(self):
        if self.mode != "lines" or self._next >= len(CHECKPOINTS):
            return
        pct = 100.0 * self.n / self.total if self.total else 100.0
        if pct + 1e-9 < CHECKPOINTS[self._next]:
            return
        while self._next < len(CHECKPOINTS) and CHECKPOINTS[self._next] <= pct + 1e-9:
            self._next += 1
        self._write()

    def _write(self):
        pct = 100.0 * self.n / self.total if self.total else 100.0
        self._last_line = time.perf_counter()
        elapsed = self._last_line - self.t0
        done = f"{self.n:.0f}/{self.total:.0f} {self.unit}"
        text = f"{self.label}: {pct:3.0f} % ({done}, {_clock(elapsed)} elapsed"
        if 0 < self.n < self.total and elapsed > 0:
            rate = self.n / elapsed
            text += f", {rate:.3g} {self.unit.split()[0]}/s, about {_clock((self.total - self.n) / rate)} left"
        if self.remark:
            text += f", {self.remark}"
        if self.failed:
            text += f", {self.failed} failed"
        self.stream.write(text + ")\n")
        self.stream.flush()

    def close(self):
        """End the line (a bar stays on screen with its last values; off a terminal, a last line
        when the work stopped short of its total)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.mode == "lines" and self.n < self.total and not self._closed:
            self._write()
        self._closed = True


class RunProgress:
    """The master's ``progress(k, n_steps)`` callback for one run, as simulated seconds.

    Calls the display only when a 1/500 of the run is done (a step costs ~100 us; the display
    stays well under 1 % of it)."""

    def __init__(self, label, h, stream=None):
        self.label, self.h, self.stream = label, h, stream
        self._p = None
        self._every = 1
        self._n = None

    def __call__(self, k, n):
        if self._p is None:
            self._n = n
            self._every = max(1, n // 500)
            self._p = Progress(n * self.h, self.label, unit="s simulated", stream=self.stream, integer=False)
        if k % self._every == 0 or k == n:
            self._p.update_to(k * self.h)

    def close(self):
        if self._p is not None:
            self._p.close()
