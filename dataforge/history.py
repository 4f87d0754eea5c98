"""Which earlier steps a sample shows as history: indices spread uniformly over the steps so far."""
from __future__ import annotations

import numpy as np

POLICIES = ("pad", "repeat")


def history_indices(t: int, n: int = 8, policy: str = "pad") -> np.ndarray:
    """(m,) int64 indices of ``n`` steps spread uniformly over the steps ``0 .. t-1`` before step ``t``.

    The indices are ``np.linspace(0, t - 1, n)`` rounded half up, so the first step is always included and
    the last one (``t - 1``) too. Fewer than ``n`` steps exist when ``t < n``; then ``policy="pad"`` returns
    the ``t`` distinct indices (the consumer pads to ``n``) and ``policy="repeat"`` returns exactly ``n``,
    repeating indices. ``t = 0`` gives no indices under either policy.
    """
    if policy not in POLICIES:
        raise ValueError(f"unknown history policy {policy!r} (expected one of {POLICIES})")
    if t < 0 or n < 0:
        raise ValueError(f"t and n must be >= 0, got t={t}, n={n}")
    if t == 0 or n == 0:
        return np.zeros(0, dtype=np.int64)
    indices = np.floor(np.linspace(0.0, t - 1, n) + 0.5).astype(np.int64)
    return np.unique(indices) if policy == "pad" else indices


def reasoning_indices(num_steps: int, n: int = 8, policy: str = "pad") -> np.ndarray:
    """(m,) int64 indices of ``n`` steps spread uniformly over a whole path of ``num_steps`` steps, first and
    last included; ``policy`` as in :func:`history_indices` for paths shorter than ``n``."""
    return history_indices(num_steps, n, policy)
