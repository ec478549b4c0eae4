"""A progress line with the step, loss and time left (tqdm when stderr is a terminal, a log
line every few percent otherwise - logs of background runs stay readable)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, desc: str, log=print, start: int = 0, enabled: bool = True):
        self.total, self.desc, self.log, self.start = total, desc, log, start
        self.t0 = time.time()
        self.bar = None
        self.enabled = enabled
        self.last_pct = -1
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=start, desc=desc, dynamic_ncols=True)

    def update(self, step: int, **values: float) -> None:
        if not self.enabled:
            return
        text = " ".join(f"{k} {v:.4g}" for k, v in values.items())
        if self.bar is not None:
            self.bar.n = step
            self.bar.set_postfix_str(text, refresh=True)
            return
        pct = int(100 * step / max(1, self.total))
        if pct // 5 != self.last_pct // 5 or step == self.total:
            self.last_pct = pct
            done = step - self.start
            el = time.time() - self.t0
            left = el / max(done, 1) * (self.total - step)
            self.log(f"{self.desc}: step {step}/{self.total} ({pct}%) {text} "
                     f"elapsed {el / 60:.1f} min, left {left / 60:.1f} min")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
