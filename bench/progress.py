"""The progress of one job: iteration, losses, rate and ETA.

On a terminal, a ``tqdm`` bar redrawn in place and fitted to the terminal's width, with a
smoothed rate and ETA; elsewhere (logs, Dask workers) no bar, one line every ~10 % of the steps
whose ETA uses the same smoothing (an exponential moving average of the step rate, so that slow
first steps, e.g. the native build, do not dominate it). ``-q`` turns both off
(:func:`bench.logs.quiet`); notes (reused checkpoints, failures) are lines on the same stream.
"""
from __future__ import annotations

import shutil
import sys
import time

SMOOTHING = 0.3  # weight of the newest rate sample (tqdm's ``smoothing`` for the bar)


def _fmt_secs(s: float) -> str:
    s = max(0, int(round(s)))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def loss_text(losses: dict, n: int = 4) -> str:
    keys = sorted(losses, key=lambda k: (k not in ("total", "loss"), k))[:n]
    return " ".join(f"{k} {losses[k]:.4g}" for k in keys if isinstance(losses[k], (int, float)))


class Progress:
    """Progress of one job on ``stream`` (default stderr); see the module docstring."""

    def __init__(self, label: str, total: int, stream=None, interval: float = 0.5):
        from bench.logs import quiet

        self.label, self.total = label, max(int(total), 0)
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.quiet = quiet()
        self.interval = interval
        self.t0 = time.perf_counter()
        self.every = max(1, self.total // 10)
        self.bar = None
        self._last = (0, self.t0)  # (step, time) of the last rate sample
        self.rate = 0.0  # smoothed steps per second

    def start(self, total: int, done: int = 0) -> None:
        """Begin counting ``total`` steps now, ``done`` of them already done (a resumed job)."""
        self.total, self.every = max(int(total), 0), max(1, int(total) // 10)
        self.t0 = time.perf_counter()
        self._last, self.rate = (int(done), self.t0), 0.0
        if self.tty and not self.quiet:
            from tqdm import tqdm

            cols = shutil.get_terminal_size().columns
            room = max(12, cols - 62)  # the rest: counts, times, rate and the total loss
            desc = self.label if len(self.label) <= room else self.label[:room - 1] + "~"
            self.bar = tqdm(total=self.total, desc=desc, file=self.stream, unit="it",
                            ncols=cols, smoothing=SMOOTHING, mininterval=self.interval,
                            leave=True, initial=int(done))

    def _sample(self, step: int) -> None:
        now = time.perf_counter()
        last_step, last_t = self._last
        if step > last_step and now > last_t:
            r = (step - last_step) / (now - last_t)
            self.rate = r if self.rate == 0.0 else SMOOTHING * r + (1 - SMOOTHING) * self.rate
            self._last = (step, now)

    def line(self, step: int, losses: dict) -> str:
        eta = (self.total - step) / self.rate if self.rate > 0 else 0.0
        return (f"{self.label}: it {step}/{self.total} {loss_text(losses)} | {self.rate:.2f} "
                f"it/s ETA {_fmt_secs(eta)}")

    def update(self, step: int, losses: dict) -> None:
        self._sample(step)
        if self.quiet:
            return
        if self.bar is not None:
            self.bar.set_postfix_str(loss_text(losses, 1), refresh=False)
            self.bar.update(step - self.bar.n)
            if step >= self.total:
                self.bar.close()
                self.bar = None
        elif step >= self.total or step % self.every == 0:
            self.stream.write(self.line(step, losses) + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def note(self, text: str) -> None:
        if self.quiet and not text.startswith("FAILED"):
            return
        msg = f"{self.label}: {text}"
        if self.bar is not None:
            self.bar.write(msg, file=self.stream)
        else:
            self.stream.write(msg + "\n")
            self.stream.flush()
