"""Fuzzing: truncated and bit-flipped recordings end in a clean error or a (partial) load, never a traceback or a hang.

Each case cuts a small sample recording (an MCAP of many chunks, ROS 1 bags
uncompressed and lz4) at a seeded byte, or flips a seeded bit (a third of
them in the first and last 4 KiB, where headers, summaries and indexes live),
then opens it and reads all of it under a time limit. The decompression bombs of :mod:`bombs`
(image headers claiming gigapixels, chunks inflating to hundreds of megabytes) are read the same
way, in a child process whose peak memory is measured.
"""

from __future__ import annotations

import subprocess
import sys
import traceback
from collections import Counter
from pathlib import Path

import pytest

from recording_check import ERROR, FULL, PARTIAL, read_everything

from bombs import BOMBS
from conftest import write_small_recording
from fuzzing import Hang, mutations, run_case
from test_import import write_ros1_bag

CASES_PER_SAMPLE = 120
PEAK_MEMORY_LIMIT = 1 << 30  # the target for any command on any crafted file


@pytest.fixture(scope="module")
def samples(tmp_path_factory) -> list[tuple[str, bytes]]:
    folder = tmp_path_factory.mktemp("fuzz_samples")
    write_small_recording(folder / "many_chunks.mcap", n=4, chunk_size=4096)
    write_ros1_bag(folder / "plain.bag", n=4, chunk_threshold=8_000)
    write_ros1_bag(folder / "lz4.bag", n=4, compression="lz4", chunk_threshold=8_000)
    return [(name, (folder / name).read_bytes()) for name in ("many_chunks.mcap", "plain.bag", "lz4.bag")]


def test_samples_load_fully(samples, tmp_path):
    for name, data in samples:
        (tmp_path / name).write_bytes(data)
        assert read_everything(tmp_path / name).outcome == FULL, name


@pytest.mark.filterwarnings("error::RuntimeWarning")  # overflow and invalid-value warnings count as failures too
def test_fuzzed_recordings_fail_well(samples, tmp_path):
    counts: Counter[str] = Counter()
    failures = []
    for seed, (name, data) in enumerate(samples):
        path = tmp_path / name
        for what, mutated in mutations(data, seed, CASES_PER_SAMPLE):
            path.write_bytes(mutated)
            try:
                counts[run_case(path)] += 1
            except Hang as exc:
                failures.append(f"{name}, {what}: hang ({exc})")
            except Exception:  # noqa: BLE001 - the point: anything but a GuiderVizError is a failure
                failures.append(f"{name}, {what}:\n{traceback.format_exc()}")
    print(f"fuzz outcomes: {dict(counts)}")
    assert not failures, f"{len(failures)} cases failed badly; first:\n{failures[0]}"
    assert sum(counts.values()) >= 300
    assert counts[ERROR] and counts[PARTIAL] and counts[FULL]


_READ_BOMBS = """
import sys
sys.path[:0] = sys.argv[1:2]
from pathlib import Path
from fuzzing import run_case
for path in sys.argv[2:]:
    print(Path(path).name, run_case(Path(path)), flush=True)
status = Path("/proc/self/status").read_text()
print("peak_kib", next(line.split()[1] for line in status.splitlines() if line.startswith("VmHWM:")), flush=True)
"""


def test_decompression_bombs_fail_well_within_memory(tmp_path):
    for name, write in BOMBS.items():
        write(tmp_path / name)
    paths = [str(tmp_path / name) for name in BOMBS]
    tests = str(Path(__file__).parent)
    child = subprocess.Popen([sys.executable, "-c", _READ_BOMBS, tests, *paths], stdout=subprocess.PIPE, text=True)
    with child.stdout:
        out = child.stdout.read()
    assert child.wait() == 0, out
    outcomes = dict(line.split(" ", 1) for line in out.splitlines())
    # The child's own high-water mark (VmHWM starts afresh at exec); getrusage's ru_maxrss would carry over
    # the RSS of the test process that spawned it, which in a full run is well above the limit by itself.
    peak_bytes = int(outcomes.pop("peak_kib")) * 1024
    assert set(outcomes) == set(BOMBS)
    assert all(outcome in (ERROR, PARTIAL) for outcome in outcomes.values()), outcomes  # refused or skipped, never read
    assert peak_bytes < PEAK_MEMORY_LIMIT, f"peak memory {peak_bytes >> 20} MiB"
