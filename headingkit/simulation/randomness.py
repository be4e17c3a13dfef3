"""Random streams read in parts: a drive made range by range draws the same numbers as a drive made at once.

A whole-drive simulation draws, from one stream, all of one quantity's numbers and then all of the next one's
(e.g. the gyro noise of every sample, then the accelerometer's). A drive made range by range reads each part with
its own copy of the stream, advanced to where that part begins; numpy's generators give the same numbers whether
an array is drawn at once or in consecutive pieces.
"""

from __future__ import annotations

import numpy as np

__all__ = ["advanced_copy"]

_BLOCK = 1 << 20
"""Normals drawn (and dropped) at a time while advancing: bounded memory (8 MB) whatever the skip."""


def advanced_copy(rng: np.random.Generator, skip: int) -> np.random.Generator:
    """A copy of ``rng`` advanced by ``skip`` standard normals; ``rng`` itself is not advanced.

    A normal draw consumes a variable number of raw outputs (the ziggurat method rejects a few), so the copy gets
    there by drawing them.
    """
    copy = np.random.Generator(type(rng.bit_generator)())
    copy.bit_generator.state = rng.bit_generator.state
    while skip > 0:
        size = min(skip, _BLOCK)
        copy.standard_normal(size)
        skip -= size
    return copy
