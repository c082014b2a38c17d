"""Evaluation engines: local processes and a real local Ray (2 CPUs) give the same steps.csv."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from guider_viz.cache import ResultCache
from guider_viz.cli import main
from guider_viz.engines import LocalEngine, RayEngine, make_engine
from guider_viz.errors import ConfigError, GuiderVizError, RecordingError
from guider_viz.evaluation import EvaluationConfig, evaluate
from guider_viz.perception.config import load_perception_config
from guider_viz.replay import Latency, ReplayConfig
from guider_viz.report.tables import steps_csv

pytest.importorskip("ray", reason="the Ray engine is tested where the [ray] extra is installed (it is in [test])")

FIXED = ReplayConfig(Latency.FIXED, 0.5)  # measured F_static runtimes would move t_s from run to run
RAY_OBJECT_STORE_BYTES = 80 * 1024 * 1024


def without_runtime(csv_text: str) -> str:
    """steps.csv without its runtime_s column (the only one that depends on the machine)."""
    rows = [line.split(",") for line in csv_text.splitlines()]
    column = rows[0].index("runtime_s")
    return "\n".join(",".join(r[:column] + r[column + 1 :]) for r in rows) + "\n"


@pytest.fixture(scope="module")
def ray_engine():
    engine = RayEngine(num_cpus=2, object_store_bytes=RAY_OBJECT_STORE_BYTES)
    yield engine
    engine.close()


@pytest.fixture(scope="module")
def recordings(sample_dir: Path) -> list[Path]:
    return [sample_dir / "fetching_medicine_trial1", sample_dir / "making_tea_trial1"]


@pytest.fixture(scope="module")
def config(sample_dir: Path) -> EvaluationConfig:
    return EvaluationConfig(
        estimators=("guider", "dragan"), replay=FIXED, perception=load_perception_config(sample_dir / "guider-viz.toml")
    )


@pytest.fixture(scope="module")
def local_csv(recordings, config, tmp_path_factory) -> str:
    cache = ResultCache(tmp_path_factory.mktemp("uncached"), enabled=False)
    return steps_csv(evaluate(recordings, config, None, cache, engine=LocalEngine(1)))


def test_ray_gives_the_local_engines_results(ray_engine, recordings, config, local_csv, tmp_path):
    done = []
    evaluations = evaluate(
        recordings, config, None, ResultCache(tmp_path, enabled=False), engine=ray_engine, progress=done.append
    )
    assert sorted(done) == sorted(recordings)  # once per recording, after its last step
    assert len(evaluations) == 2 * 2 * 2  # two recordings, two steps each, two estimators
    assert without_runtime(steps_csv(evaluations)) == without_runtime(local_csv)
    per_recording = RayEngine(per_step=False)  # the same Ray, a task per recording
    assert not per_recording.splits_steps
    evaluations = evaluate(recordings, config, None, ResultCache(tmp_path, enabled=False), engine=per_recording)
    assert without_runtime(steps_csv(evaluations)) == without_runtime(local_csv)


def test_local_processes_give_the_same_results(recordings, config, local_csv, tmp_path):
    evaluations = evaluate(recordings, config, None, ResultCache(tmp_path, enabled=False), jobs=2)
    assert without_runtime(steps_csv(evaluations)) == without_runtime(local_csv)


def test_ray_workers_share_the_replay_cache(ray_engine, recordings, config, tmp_path):
    cache = ResultCache(tmp_path / "cache")
    first = evaluate(recordings[:1], config, None, cache, engine=ray_engine)
    entries = sorted(p.name for p in (tmp_path / "cache").rglob("*.pkl.z"))
    assert len(entries) == 2  # one per step, written by the workers into the shared folder
    again = evaluate(recordings[:1], config, None, cache, engine=LocalEngine(1))
    assert steps_csv(again) == steps_csv(first)  # cache hits: even the runtimes are the cached ones


def test_cli_evaluate_on_ray_writes_the_same_report(ray_engine, recordings, local_csv, tmp_path, monkeypatch):
    monkeypatch.setenv("GUIDER_VIZ_CACHE", str(tmp_path / "cache"))
    args = [
        "evaluate",
        *map(str, recordings),
        "--estimator",
        "guider,dragan",
        "--latency",
        "fixed",
        "--no-cache",
        "--out",
        str(tmp_path / "report"),
        "--engine",
        "ray",
    ]
    assert main(args) == 0  # joins the Ray this process already runs in
    assert without_runtime((tmp_path / "report" / "steps.csv").read_text()) == without_runtime(local_csv)
    assert (tmp_path / "report" / "report.html").exists()


def test_cli_joins_a_running_cluster_by_address(ray_engine, recordings, local_csv, tmp_path):
    import ray

    address = ray.get_runtime_context().gcs_address  # the test's local Ray, joined as a cluster by a second driver
    env = {**os.environ, "GUIDER_VIZ_CACHE": str(tmp_path / "cache")}
    out = tmp_path / "report"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "guider_viz.cli",
            "evaluate",
            str(recordings[0]),
            "--estimator",
            "guider,dragan",
            "--latency",
            "fixed",
            "--no-cache",
            "--out",
            str(out),
            "--engine",
            "ray",
            "--address",
            address,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert f"Ray at {address}" in run.stderr  # the progress line names the cluster
    first_recording_rows = without_runtime(local_csv).splitlines()[: 1 + 4]
    assert without_runtime(out.joinpath("steps.csv").read_text()).splitlines() == first_recording_rows
    assert ray.is_initialized() and ray.cluster_resources()["CPU"] == 2  # the other driver left the cluster running


def test_a_bad_recording_is_the_same_one_line_error_on_ray(ray_engine, config, tmp_path):
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap file")
    with pytest.raises(RecordingError) as local:
        evaluate([broken], config, None, ResultCache(tmp_path, enabled=False), engine=LocalEngine(1))
    with pytest.raises(RecordingError) as remote:
        evaluate([broken], config, None, ResultCache(tmp_path, enabled=False), engine=ray_engine)
    assert str(remote.value) == str(local.value) and str(broken) in str(remote.value)


def test_engine_options_are_checked():
    with pytest.raises(ConfigError, match="need --engine ray"):
        make_engine("local", address="127.0.0.1:6379")
    with pytest.raises(ConfigError, match="need --engine ray"):
        make_engine("local", ray_tasks="recording")
    with pytest.raises(ConfigError, match="--jobs"):
        make_engine("ray", jobs=2)
    with pytest.raises(ConfigError, match=">= 1"):
        make_engine("local", jobs=0)


def test_missing_ray_is_a_clear_error(monkeypatch, capsys, tmp_path, recordings):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets where the extra is not installed
    with pytest.raises(GuiderVizError, match=r"pip install 'guider-viz\[ray\]'"):
        RayEngine()
    assert main(["evaluate", str(recordings[0]), "--out", str(tmp_path / "r"), "--engine", "ray"]) == 2
    assert "guider-viz[ray]" in capsys.readouterr().err


def test_a_sweep_on_ray_ranks_like_the_local_engine(ray_engine, recordings, config, tmp_path):
    from guider_viz.sweep import parse_axis, points, run_sweep, sweep_csv

    settings = points([parse_axis("intent.guider.beta=1,16", config)])
    cache = ResultCache(tmp_path, enabled=False)
    local = run_sweep(recordings[:1], config, settings, None, cache, LocalEngine(1))
    remote = run_sweep(recordings[:1], config, settings, None, cache, ray_engine)
    assert remote == local and sweep_csv(remote) == sweep_csv(local)


def test_a_worker_keeps_a_recording_open_between_its_steps_until_it_changes(small_recording):
    from guider_viz.config import RecordingConfig
    from guider_viz.engines.worker import MAX_OPEN, close_worker_sessions, worker_session

    path, _ = small_recording
    try:
        first = worker_session(path, RecordingConfig())
        assert worker_session(path, RecordingConfig()) is first  # the next step of the same recording
        assert worker_session(path, RecordingConfig(pair_tolerance_s=0.05)) is not first  # read otherwise
        data = next(p for p in path.iterdir() if p.suffix == ".mcap")
        os.utime(data, ns=(data.stat().st_atime_ns, data.stat().st_mtime_ns + 10**9))  # rewritten since
        again = worker_session(path, RecordingConfig())
        assert again is not first and again.recording.fingerprint == first.recording.fingerprint
        from guider_viz.engines import worker

        assert len(worker._open) <= MAX_OPEN
    finally:
        close_worker_sessions()
