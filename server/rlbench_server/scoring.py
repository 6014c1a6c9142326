"""Evaluation seeds the agent never sees, and the statistics of the result record."""

from __future__ import annotations

import hashlib
import math

import numpy as np
from scipy.special import stdtrit  # Student-t quantile; far lighter to import than scipy.stats


class EvaluationSeeds:
    """Per-session evaluation seeds derived from a server-side secret.

    seed_i = first 8 bytes of SHA-256(secret || session || i), big-endian. The record
    carries SHA-256(secret || session) as a commitment: revealing the secret later lets
    anyone recompute the seeds and check the commitment.
    """

    def __init__(self, secret: bytes, session: bytes):
        self._material = secret + session
        self.commitment = "sha256:" + hashlib.sha256(self._material).hexdigest()

    def seed(self, episode: int) -> int:
        digest = hashlib.sha256(self._material + episode.to_bytes(8, "big")).digest()
        return int.from_bytes(digest[:8], "big")

    def generator(self, episode: int) -> np.random.Generator:
        return np.random.default_rng(self.seed(episode))


def mean_with_ci95(values, mean: float | None = None) -> tuple[float, list[float] | None]:
    """The mean and its two-sided 95% Student-t interval (None for fewer than 2 values).

    `mean`, if given, replaces the values' own mean as the centre (a trace life's average reward,
    whose blocks may differ in length by one step); the half-width is always the values'.
    """
    values = np.asarray(values, dtype=np.float64)
    mean = float(values.mean()) if mean is None else float(mean)
    if values.size < 2:
        return mean, None
    half_width = stdtrit(values.size - 1, 0.975) * values.std(ddof=1) / math.sqrt(values.size)
    return mean, [mean - float(half_width), mean + float(half_width)]
