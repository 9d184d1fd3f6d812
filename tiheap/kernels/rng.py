"""Counter-based random numbers: a hash of (seed, stream, shake, site, ...).

`ti.random()` depends on which thread serves a site, so it is neither
reproducible across thread counts nor restartable. Here every random number
is a pure function of global indices: the same seed gives the same bits on
any number of threads and on any backend, and the random state of a run is
just its counters (nothing to save in a checkpoint).

The mixer is Chris Wellons' `lowbias32` (a 32-bit integer finaliser with
low avalanche bias). Its NumPy twin lives in tests/reference.py and must
stay bit-identical; tests check that.
"""

import taichi as ti

STREAM_INIT = 1  # initial layer noise
STREAM_HOP = 2  # hop displacements

GOLDEN = 0x9E3779B9


@ti.func
def lowbias32(x: ti.u32) -> ti.u32:
    x ^= x >> 16
    x *= ti.u32(0x7FEB352D)
    x ^= x >> 15
    x *= ti.u32(0x846CA68B)
    x ^= x >> 16
    return x


@ti.func
def combine(h: ti.u32, x: ti.u32) -> ti.u32:
    """Fold one more counter into the key."""
    return lowbias32((h ^ x) + ti.u32(GOLDEN))


@ti.func
def key(seed: ti.u32, stream: ti.u32) -> ti.u32:
    return combine(lowbias32(seed), stream)


@ti.func
def uniform01(h: ti.u32) -> ti.f32:
    """The top 24 bits as a float in [0, 1), exactly representable in f32."""
    return ti.cast(h >> 8, ti.f32) * (1.0 / 16777216.0)
