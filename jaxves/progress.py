"""A text progress bar with elapsed time and ETA, for runs (simulated time) and sweeps (members)."""
from __future__ import annotations

import math
import sys
import time

__all__ = ["ProgressBar", "TIME", "MEMBERS"]

#: labels of the count: simulated time (``simulate(progress=...)``) and members of a sweep
TIME = "t = {done:8.3f} / {total:g} t_c"
MEMBERS = "{done:.0f} / {total:g} members"


def _fmt_duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class ProgressBar:
    """Progress bar, elapsed time and ETA; call it as ``bar(done, total)`` (simulate's ``progress=``).

    total: the end of the count (t_end for a run); label: the text of the count,
    a format string with {done} and {total} (``TIME`` or ``MEMBERS``). The ETA
    uses the rate measured after the first update, which includes the
    compilation. On a terminal the line is redrawn in place, otherwise one line
    is written per update; ``close()`` ends the line.
    """

    def __init__(self, total: float, stream=None, width: int = 28, label: str = TIME):
        self.total = float(total)
        self.stream = stream
        self.width = width
        self.label = label
        self.started = time.monotonic()
        self.first = None
        self.drawn = False

    def _out(self):
        return self.stream if self.stream is not None else sys.stderr

    def update(self, done, total=None, note: str = ""):
        """Show ``done`` of ``total`` (default: the constructor's), with an optional note after the ETA."""
        total = self.total if total is None else float(total)
        done = float(done)
        now = time.monotonic()
        if self.first is None:
            self.first = (now, done)
            eta = math.inf
        else:
            dt_wall, dt_done = now - self.first[0], done - self.first[1]
            eta = dt_wall / dt_done * (total - done) if dt_done > 0 else math.inf
        frac = min(1.0, max(0.0, done / total)) if total > 0 else 1.0
        filled = int(round(self.width * frac))
        line = (f"[{'#' * filled}{'.' * (self.width - filled)}] {self.label.format(done=done, total=total)} "
                f"{100 * frac:5.1f}%  elapsed {_fmt_duration(now - self.started)}  ETA {_fmt_duration(eta)}"
                + (f"  {note}" if note else ""))
        out = self._out()
        if getattr(out, "isatty", lambda: False)():
            out.write("\r" + line)
            self.drawn = True
        else:
            out.write(line + "\n")
        out.flush()

    def __call__(self, done, total=None):
        self.update(done, total)

    def close(self):
        """End the redrawn line (on a terminal)."""
        if self.drawn:
            self._out().write("\n")
            self._out().flush()
            self.drawn = False
