"""The simulated laser position sensor: Gaussian noise, quantisation, an optional sample of delay.

Shared by the offline simulator and the virtual transport so that both see the same
measurements for the same seed. Noise is drawn in blocks from one numpy Generator: the stream
of a seeded Generator does not depend on the block size, so a block refill every few thousand
samples changes nothing but keeps per-sample cost to an index and a float.
"""

from __future__ import annotations

import numpy as np

from maglev_hil.config import SensorConfig

_BLOCK = 4096


class SimulatedSensor:
    """measure(x1) -> the reading of x1 [m] the controller gets at this sample."""

    def __init__(self, cfg: SensorConfig, seed: int | None = 0,
                 noise_std_m: float | None = None) -> None:
        self.sigma = cfg.noise_std_m if noise_std_m is None else noise_std_m
        self.q = cfg.quantization_m
        self.delay = cfg.delay_samples
        self._rng = np.random.default_rng(seed)
        self._noise = np.empty(0)
        self._i = 0
        self._held: float | None = None

    def _next_noise(self) -> float:
        if self._i >= self._noise.size:
            self._noise = self._rng.standard_normal(_BLOCK)
            self._i = 0
        n = float(self._noise[self._i])
        self._i += 1
        return n

    def measure(self, x1_m: float) -> float:
        y = x1_m + self.sigma * self._next_noise()
        if self.q > 0.0:
            y = self.q * round(y / self.q)
        if self.delay:
            held, self._held = self._held, y
            return y if held is None else held
        return y


def noise_matrix(seeds: list[int], steps: int) -> np.ndarray:
    """Standard-normal noise of shape (steps, len(seeds)), column i the stream of seeds[i]."""
    return np.stack([np.random.default_rng(s).standard_normal(steps) for s in seeds], axis=1)
