"""Numba options in one place, the on-disk cache, and the explicit RNG of every kernel.

Every kernel is compiled with `cache=True, nogil=True`: cached so that compile
time never lands in a decision after the first run, GIL-free so that the
service can plan in threads.

numba's cache checks only the timestamp of the file that defines a function,
not of the files whose kernels it calls (and inlines). So that an edit in one
planner module can never leave a stale kernel in another's cache, the cache
lives in a folder named by a hash of all planner sources (unless the user set
NUMBA_CACHE_DIR themselves).

Randomness is explicit: kernels take a `rng` state array (xoroshiro128+, two
uint64 words) and never touch numba's global generator, so a seed passed from
Python fixes every draw, whatever thread runs the kernel.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
import numpy as np

_PACKAGE_DIR = Path(__file__).resolve().parent


def _sources_hash() -> str:
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE_DIR.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    digest.update(numba.__version__.encode())
    return digest.hexdigest()[:16]


def _configure_cache() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    numba.config.CACHE_DIR = str(base / "uav-search" / "numba" / _sources_hash())


_configure_cache()

JIT_OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def jit(function):  # noqa: ANN001, ANN201 - a decorator
    """`numba.njit` with the project's options."""
    return numba.njit(**JIT_OPTIONS)(function)


# --- RNG: splitmix64 to seed, xoroshiro128+ to draw ------------------------------------------

_MASK = (1 << 64) - 1


def _splitmix64(x: int) -> tuple[int, int]:
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    z = x
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return x, z ^ (z >> 31)


def make_rng(seed: int, stream: int = 0) -> np.ndarray:
    """An RNG state for kernels, from a seed and a stream number (e.g. a decision index).

    Different (seed, stream) pairs give independent-looking sequences; the same
    pair gives the same sequence every time.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed: {seed!r} is not a non-negative integer")
    x = (int(seed) * 0xD1342543DE82EF95 + int(stream) * 0x9E3779B97F4A7C15 + 1) & _MASK
    x, first = _splitmix64(x)
    x, second = _splitmix64(x)
    if first == 0 and second == 0:
        second = 1
    return np.array([first, second], dtype=np.uint64)


def seed_from(seed: int | np.random.Generator | None) -> int:
    """Turn `None | int | numpy Generator` into a non-negative integer seed."""
    if seed is None:
        return int.from_bytes(os.urandom(8), "little") >> 1
    if isinstance(seed, np.random.Generator):
        return int(seed.integers(0, 2**62))
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed: {seed!r} is not a non-negative integer")
    return int(seed)


@jit
def rng_advance(s0: np.uint64, s1: np.uint64) -> tuple[np.uint64, np.uint64, np.uint64]:
    """One xoroshiro128+ step on a state held in locals: (draw, new s0, new s1). A hot loop
    keeps its state in registers this way and stores it back once (`rng_next` per draw
    goes through memory)."""
    result = s0 + s1
    s1 ^= s0
    s0 = ((s0 << np.uint64(24)) | (s0 >> np.uint64(40))) ^ s1 ^ (s1 << np.uint64(16))
    s1 = (s1 << np.uint64(37)) | (s1 >> np.uint64(27))
    return result, s0, s1


@jit
def rng_next(rng: np.ndarray) -> np.uint64:
    result, rng[0], rng[1] = rng_advance(rng[0], rng[1])
    return result


@jit
def rng_uniform(rng: np.ndarray) -> float:
    """A float in [0, 1) with 53 random bits."""
    return float(rng_next(rng) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@jit
def rng_int(rng: np.ndarray, bound: int) -> int:
    """An integer in 0..bound-1 (bound >= 1)."""
    value = int(rng_uniform(rng) * bound)
    return value if value < bound else bound - 1


@jit
def sample_cdf(rng: np.ndarray, cdf: np.ndarray) -> int:
    """Index i with probability cdf[i] - cdf[i-1]; cdf ends at its total (need not be 1)."""
    u = rng_uniform(rng) * cdf[cdf.shape[0] - 1]
    lo = 0
    hi = cdf.shape[0] - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[mid] > u:
            hi = mid
        else:
            lo = mid + 1
    return lo


@jit
def rng_in_mask(rng: np.ndarray, mask: int, count: int) -> int:
    """Uniformly one of the set bits 0..count-1 of `mask` (bit 0 if none is set)."""
    total = 0
    for a in range(count):
        if (mask >> a) & 1:
            total += 1
    if total == 0:
        return 0
    pick = rng_int(rng, total)
    for a in range(count):
        if (mask >> a) & 1:
            if pick == 0:
                return a
            pick -= 1
    return 0


@jit
def build_alias(cdf: np.ndarray, threshold: np.ndarray, alias: np.ndarray) -> None:
    """Walker's alias table of the distribution `cdf` describes (Vose's construction), for
    `sample_alias`: a draw in O(1) where `sample_cdf` takes a binary search."""
    count = cdf.shape[0]
    total = cdf[count - 1]
    small = np.empty(count, dtype=np.int64)
    large = np.empty(count, dtype=np.int64)
    n_small = 0
    n_large = 0
    previous = 0.0
    for i in range(count):
        threshold[i] = (cdf[i] - previous) * count / total
        previous = cdf[i]
        alias[i] = i
        if threshold[i] < 1.0:
            small[n_small] = i
            n_small += 1
        else:
            large[n_large] = i
            n_large += 1
    while n_small > 0 and n_large > 0:
        n_small -= 1
        lo = small[n_small]
        hi = large[n_large - 1]
        alias[lo] = hi
        threshold[hi] -= 1.0 - threshold[lo]
        if threshold[hi] < 1.0:
            n_large -= 1
            small[n_small] = hi
            n_small += 1
    # What is left is 1 up to rounding.
    for k in range(n_large):
        threshold[large[k]] = 1.0
    for k in range(n_small):
        threshold[small[k]] = 1.0


@jit
def sample_alias(rng: np.ndarray, threshold: np.ndarray, alias: np.ndarray) -> int:
    """Index i with the probability the alias table (`build_alias`) was built for; one draw."""
    u = rng_uniform(rng) * threshold.shape[0]
    i = min(int(u), threshold.shape[0] - 1)
    return i if u - i < threshold[i] else alias[i]
