"""Seeded mutations of a recording and a watchdog that reads one under a time limit, for the fuzz test and
benchmarks/bench_fuzz.py."""

from __future__ import annotations

import faulthandler
import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from recording_check import read_everything

TIME_LIMIT_S = 10
EDGE_BYTES = 4096


class Hang(BaseException):
    """Raised by the watchdog; a BaseException so that no handler in the library swallows it."""


def mutations(data: bytes, seed: int, count: int) -> Iterator[tuple[str, bytes]]:
    """Seeded truncations and single-bit flips of ``data``, alternating (a third of the flips in the first and last
    ``EDGE_BYTES``, where headers, summaries and indexes live)."""
    rng = np.random.default_rng(seed)
    size = len(data)
    for k in range(count):
        if k % 2 == 0:
            cut = int(rng.integers(0, size))
            yield f"cut at byte {cut}", data[:cut]
            continue
        region = k % 6
        if region == 1:
            pos = int(rng.integers(0, min(EDGE_BYTES, size)))
        elif region == 3:
            pos = int(rng.integers(max(0, size - EDGE_BYTES), size))
        else:
            pos = int(rng.integers(0, size))
        bit = int(rng.integers(0, 8))
        flipped = bytearray(data)
        flipped[pos] ^= 1 << bit
        yield f"bit {bit} of byte {pos} flipped", bytes(flipped)


def run_case(path: Path, time_limit_s: float = TIME_LIMIT_S) -> str:
    """The outcome of reading all of ``path``; Hang past the time limit (a C-level hang aborts the run)."""

    def on_alarm(signum: int, frame: object) -> None:
        raise Hang(f"no result after {time_limit_s} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, time_limit_s)
    faulthandler.dump_traceback_later(time_limit_s * 6, exit=True)
    try:
        return read_everything(path).outcome
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, previous)
