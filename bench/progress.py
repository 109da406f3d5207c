"""The one progress line per job: iteration, losses, rate and ETA."""
from __future__ import annotations

import sys
import time


def _fmt_secs(s: float) -> str:
    s = max(0, int(round(s)))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """One progress line per job on ``stream``: iteration, losses, rate and ETA.

    On a terminal the line is redrawn in place (at most ``interval`` s apart); elsewhere (logs,
    Dask workers) a line is written every ~10 % of the steps.
    """

    def __init__(self, label: str, total: int, stream=None, interval: float = 0.5):
        self.label, self.total = label, max(int(total), 0)
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval
        self.t0 = time.perf_counter()
        self.last = -1.0
        self.every = max(1, self.total // 10)

    def line(self, step: int, losses: dict) -> str:
        el = time.perf_counter() - self.t0
        rate = step / el if el > 0 else 0.0
        eta = (self.total - step) / rate if rate > 0 else 0.0
        keys = sorted(losses, key=lambda k: (k not in ("total", "loss"), k))[:4]
        ls = " ".join(f"{k} {losses[k]:.4g}" for k in keys
                      if isinstance(losses[k], (int, float)))
        return (f"{self.label}: it {step}/{self.total} {ls} | {rate:.2f} it/s "
                f"ETA {_fmt_secs(eta)}")

    def update(self, step: int, losses: dict) -> None:
        now = time.perf_counter()
        done = step >= self.total
        if self.tty:
            if done or now - self.last >= self.interval:
                # carriage return + erase to the end of the line: redraw in place
                self.stream.write("\r" + self.line(step, losses) + "\x1b[K" + ("\n" if done else ""))
                self.stream.flush()
                self.last = now
        elif done or step % self.every == 0:
            self.stream.write(self.line(step, losses) + "\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()
