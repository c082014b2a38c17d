"""The bundled sample data: a TOML list of trials rendered into rosbag2 folders on first use.

Generation is seeded and deterministic; a recording is regenerated only when
its trial spec or the simulator settings change (``spec_hash`` in its ground
truth) or when asked to. One process at a time generates into a folder (a lock
file in it): another one (a second test worker, ``guider-viz sample`` beside the
tests) waits, then finds the recordings current and reads them.
"""

from __future__ import annotations

import fcntl
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import fields
from pathlib import Path

from tqdm import tqdm

from guider_viz.config import CONFIG_FILE_NAME, read_toml
from guider_viz.errors import ConfigError
from guider_viz.annotations.ground_truth import load_ground_truth
from guider_viz.sim.trial import SimSettings, StepSpec, TrialSpec, simulate_trial, spec_hash

_TRIAL_SPACING_NS = 3600 * 10**9  # each trial starts an hour after the previous one
LOCK_NAME = ".generating.lock"


def load_trials(path: Path) -> tuple[SimSettings, tuple[TrialSpec, ...]]:
    """Read ``[settings]`` and the ``[[trial]]`` list of a sample spec file."""
    raw = read_toml(path)
    settings_raw = raw.get("settings", {})
    known = {f.name for f in fields(SimSettings)} - {"intrinsics", "start_ns"}
    unknown = set(settings_raw) - known
    if unknown:
        raise ConfigError(f"{path}: unknown settings {sorted(unknown)}")
    settings = SimSettings(**settings_raw)
    trials = []
    for i, t in enumerate(raw.get("trial", [])):
        try:
            steps = tuple(StepSpec(str(s["name"]), str(s["target"])) for s in t["steps"])
            trials.append(TrialSpec(str(t["scenario"]), int(t["trial"]), int(t["seed"]), steps))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(
                f"{path}: trial {i + 1} is malformed ({exc!r}); it needs scenario, trial, seed and steps"
            ) from None
    if not trials:
        raise ConfigError(f"{path}: no [[trial]] entries")
    names = [t.recording_name for t in trials]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: duplicate scenario/trial pairs")
    return settings, tuple(trials)


def _is_current(folder: Path, spec: TrialSpec, settings: SimSettings) -> bool:
    try:
        truth = load_ground_truth(folder)
    except Exception:  # noqa: BLE001 - a broken sidecar means "regenerate"
        return False
    return truth is not None and truth.spec_hash == spec_hash(spec, settings) and (folder / "metadata.yaml").exists()


def _simulate(spec: TrialSpec, out: Path, settings: SimSettings, start_ns: int) -> Path:
    simulate_trial(spec, out, settings, start_ns=start_ns)
    return out


def _copy_if_changed(source: Path, target: Path) -> None:
    """``target`` holds ``source``'s bytes afterwards; rewritten (atomically) only when they differ, so a process
    reading it meanwhile never sees a partial file."""
    data = source.read_bytes()
    if target.is_file() and target.read_bytes() == data:
        return
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    tmp.replace(target)


def generate_sample_data(spec_path: Path, out_dir: Path, *, force: bool = False, jobs: int = 0) -> list[Path]:
    """Render every trial of ``spec_path`` into ``out_dir`` (skipping current ones), with a progress bar; waits while
    another process generates into ``out_dir``."""
    settings, trials = load_trials(spec_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / LOCK_NAME, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        _generate(spec_path, out_dir, settings, trials, force, jobs)
    return [out_dir / spec.recording_name for spec in trials]


def _generate(
    spec_path: Path, out_dir: Path, settings: SimSettings, trials: tuple[TrialSpec, ...], force: bool, jobs: int
) -> None:
    settings_file = spec_path.parent / CONFIG_FILE_NAME
    if settings_file.is_file():
        _copy_if_changed(settings_file, out_dir / CONFIG_FILE_NAME)
    todo = []
    for i, spec in enumerate(trials):
        folder = out_dir / spec.recording_name
        if force or not _is_current(folder, spec, settings):
            todo.append((spec, folder, settings.start_ns + i * _TRIAL_SPACING_NS))
    todo.sort(key=lambda item: -len(item[0].steps))  # longest first, so the last worker does not finish alone
    workers = min(len(todo), jobs or os.cpu_count() or 1)
    if todo:
        with (
            ProcessPoolExecutor(max_workers=max(workers, 1)) as pool,
            tqdm(total=len(todo), desc="simulating trials", unit="trial") as bar,
        ):
            futures = {}
            for spec, folder, start in todo:
                for stale in folder.glob("*") if folder.exists() else ():
                    stale.unlink()
                futures[pool.submit(_simulate, spec, folder, settings, start)] = spec
            for future in as_completed(futures):
                future.result()
                bar.set_postfix_str(futures[future].recording_name)
                bar.update()
