"""When the verification of a retrieval shortlist may stop early (``shortlist.verified_enough``)."""

from types import SimpleNamespace

import numpy as np

from surveyor.geometry.shortlist import verification_stop, verified_enough


def test_enough_needs_twice_the_count_strong_and_the_count_spread_apart():
    walk = np.c_[np.linspace(0.0, 0.09, 10), np.zeros(10), np.zeros(10)]  # 1 cm steps
    strong = [60.0] * 10
    # Ten strong neighbours within 9 cm: not spread enough for a 5 cm diversity distance.
    assert not verified_enough(walk, strong, 5, min_inliers=30, min_dist=0.05)
    assert verified_enough(walk, strong, 5, min_inliers=30, min_dist=0.015)
    # Spread but too few strong ones (weak candidates do not count).
    assert not verified_enough(walk, [60.0] * 9 + [29.0], 5, min_inliers=30, min_dist=0.015)
    assert not verified_enough(walk[:0], [], 5, min_inliers=30, min_dist=0.0)


def test_stop_rule_takes_its_distance_from_the_shortlist_before_verification():
    C = np.c_[np.arange(20.0), np.zeros(20), np.zeros(20)]  # references 1 m apart on a line
    done = [SimpleNamespace(reference_index=i, inliers=50) for i in range(10)]
    # Shortlist spread 19 m → 3.8 m apart needed: 0, 4, 8 only → not 5 apart among 0..9.
    assert not verification_stop(C, list(range(20)), 5, 30)(done)
    # Shortlist spread 9 m → 1.8 m: 0, 2, 4, 6, 8 → enough.
    assert verification_stop(C, list(range(10)), 5, 30)(done)
    assert not verification_stop(C, list(range(10)), 5, 60)(done)  # none is strong
    assert not verification_stop(C, list(range(10)), 5, 30)(done[:9])  # 9 < 2 × 5
