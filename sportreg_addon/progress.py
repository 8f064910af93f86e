"""Progress of a run: ``progress(stage, i, n)`` callbacks, with an ETA for those that take ``eta_s=``."""

import inspect
import time


def accepts_eta(callback):
    try:
        inspect.signature(callback).bind("stage", 0, 1, eta_s=None)
        return True
    except (TypeError, ValueError):
        return False


class StageProgress:
    """Forwards (stage, i, n) and an ETA from the rate since the stage's first report."""

    def __init__(self, callback):
        self.callback = callback
        self.with_eta = callback is not None and accepts_eta(callback)
        self.stage, self.t0, self.i0 = None, 0.0, 0
        self.last = None

    def __call__(self, stage, i, n):
        if self.callback is None:
            return
        if (stage, i, n) == self.last:
            return  # the same step reported twice (a stage's start and its first sub-step)
        self.last = (stage, i, n)
        now = time.perf_counter()
        if stage != self.stage:
            self.stage, self.t0, self.i0 = stage, now, i
        eta = None
        if i > self.i0:
            eta = (now - self.t0) / (i - self.i0) * max(n - i, 0)
        if self.with_eta:
            self.callback(stage, i, n, eta_s=eta)
        else:
            self.callback(stage, i, n)
