"""Random message contents for the CDR tests (test/ground/test_cdr.py, test/nodes/test_cdr_rclpy.py)."""
from __future__ import annotations

import numpy as np

WORDS = ["", "a", "ab", "abc", "abcd", "FL_hip_joint", "RR_calf_joint", "é", "関節", "x" * 17]


def random_text(rng) -> str:
    if rng.random() < 0.5:
        return str(rng.choice(WORDS))
    return "".join(rng.choice(list("abcdefgh_é")) for _ in range(int(rng.integers(0, 12))))


def random_doubles(rng, n: int) -> np.ndarray:
    """Doubles over many magnitudes, a tenth of them special: NaN, +-inf, +-0, the smallest denormal."""
    v = rng.normal(scale=10.0 ** rng.integers(-3, 6), size=n)
    special = rng.random(n) < 0.1
    v[special] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324], size=int(special.sum()))
    return v
