"""A progress bar over shakes (tqdm), silent when not on a terminal."""

from __future__ import annotations

import sys

from .simulation import Callback, ShakeRecord, Simulation


class ProgressBar(Callback):
    def __init__(self, total: int, enabled: bool | None = None) -> None:
        self.total = total
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._bar = None

    def start(self, sim: Simulation) -> None:
        if self.enabled and self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, initial=sim.k, unit="shake",
                             dynamic_ncols=True, file=sys.stderr)

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:
        if self._bar is not None and record.k > 0:
            self._bar.update(record.k - self._bar.n)
            self._bar.set_postfix(V=f"{record.V:.3g}", sweeps=record.sweeps, refresh=False)

    def finish(self, sim: Simulation) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
