"""Small LeRobot datasets (v2.1 and v3.0) written with the real writers: pyarrow parquet and PyAV mp4.

Frame ``i`` of episode ``e`` has joint state ``STATE(e, i)`` and, in every camera, a uniform grey of
``grey(e, i)``, so a reader can check it decoded the right video frame at each timestamp.
"""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

FPS = 10
WIDTH, HEIGHT = 64, 48
CAMERAS = ("observation.images.wrist", "observation.images.front")
LENGTHS = (12, 9)  # frames of episodes 0 and 1
TASKS = ("pick the tea bag", "open the drawer")


def state(episode: int, i: int) -> list[float]:
    """Franka 7 joints + gripper width."""
    return [0.1 * episode + 0.01 * i + 0.001 * j for j in range(7)] + [0.04 - 0.001 * i]


def grey(episode: int, i: int, camera: int = 0) -> int:
    return 30 + 12 * i + 60 * episode + 5 * camera


def _features() -> dict:
    video = {
        "dtype": "video",
        "shape": [HEIGHT, WIDTH, 3],
        "names": ["height", "width", "channels"],
        "info": {"video.fps": FPS, "video.codec": "h264", "video.pix_fmt": "yuv420p"},
    }
    return {
        "observation.state": {"dtype": "float32", "shape": [8], "names": None},
        "action": {"dtype": "float32", "shape": [7], "names": None},
        **{camera: video for camera in CAMERAS},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def _rows(episodes: tuple[int, ...], first_index: int = 0) -> pa.Table:
    rows = {
        "observation.state": [],
        "action": [],
        "timestamp": [],
        "frame_index": [],
        "episode_index": [],
        "index": [],
        "task_index": [],
    }
    k = first_index
    for e in episodes:
        for i in range(LENGTHS[e]):
            rows["observation.state"].append(state(e, i))
            rows["action"].append(state(e, i)[:7])
            rows["timestamp"].append(i / FPS)
            rows["frame_index"].append(i)
            rows["episode_index"].append(e)
            rows["index"].append(k)
            rows["task_index"].append(e)
            k += 1
    return pa.table(
        {
            "observation.state": pa.array(rows["observation.state"], pa.list_(pa.float32())),
            "action": pa.array(rows["action"], pa.list_(pa.float32())),
            "timestamp": pa.array(rows["timestamp"], pa.float32()),
            **{
                name: pa.array(rows[name], pa.int64())
                for name in ("frame_index", "episode_index", "index", "task_index")
            },
        }
    )


def write_video(path: Path, episodes: tuple[int, ...], camera: int, faststart: bool = False) -> None:
    """An H.264 mp4 whose frames are the uniform greys of ``episodes`` one after the other, at FPS
    (with ``faststart``, its index before the frames, as for streaming)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w", options={"movflags": "faststart"} if faststart else {}) as container:
        stream = container.add_stream("libx264", rate=FPS)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        stream.options = {"crf": "10", "g": "4"}
        for e in episodes:
            for i in range(LENGTHS[e]):
                frame = np.full((HEIGHT, WIDTH, 3), grey(e, i, camera), dtype=np.uint8)
                container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def _info(root: Path, version: str, data_path: str, video_path: str) -> None:
    info = {
        "codebase_version": version,
        "robot_type": "franka",
        "total_episodes": len(LENGTHS),
        "total_frames": sum(LENGTHS),
        "total_tasks": len(TASKS),
        "chunks_size": 1000,
        "fps": FPS,
        "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": data_path,
        "video_path": video_path,
        "features": _features(),
    }
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))


def write_v21(root: Path) -> Path:
    """A v2.1 dataset: one parquet and one mp4 per camera per episode, episodes.jsonl and tasks.jsonl."""
    _info(
        root,
        "v2.1",
        "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
    )
    first = 0
    for e, length in enumerate(LENGTHS):
        path = root / "data" / "chunk-000" / f"episode_{e:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_rows((e,), first), path)
        first += length
        for c, camera in enumerate(CAMERAS):
            write_video(root / "videos" / "chunk-000" / camera / f"episode_{e:06d}.mp4", (e,), c)
    (root / "meta" / "episodes.jsonl").write_text(
        "".join(
            json.dumps({"episode_index": e, "tasks": [TASKS[e]], "length": n}) + "\n" for e, n in enumerate(LENGTHS)
        )
    )
    (root / "meta" / "tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": k, "task": t}) + "\n" for k, t in enumerate(TASKS))
    )
    return root


def write_v30(root: Path) -> Path:
    """A v3.0 dataset: both episodes in one parquet and one mp4 per camera, episodes and tasks as parquet."""
    _info(
        root,
        "v3.0",
        "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
    )
    episodes = tuple(range(len(LENGTHS)))
    data = root / "data" / "chunk-000" / "file-000.parquet"
    data.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(_rows(episodes), data)
    for c, camera in enumerate(CAMERAS):
        write_video(root / "videos" / camera / "chunk-000" / "file-000.mp4", episodes, c)
    starts = np.concatenate([[0], np.cumsum(LENGTHS)])
    columns = {
        "episode_index": list(episodes),
        "tasks": [[TASKS[e]] for e in episodes],
        "length": list(LENGTHS),
        "data/chunk_index": [0, 0],
        "data/file_index": [0, 0],
        "dataset_from_index": starts[:-1].tolist(),
        "dataset_to_index": starts[1:].tolist(),
    }
    for camera in CAMERAS:
        columns[f"videos/{camera}/chunk_index"] = [0, 0]
        columns[f"videos/{camera}/file_index"] = [0, 0]
        columns[f"videos/{camera}/from_timestamp"] = (starts[:-1] / FPS).tolist()
        columns[f"videos/{camera}/to_timestamp"] = (starts[1:] / FPS).tolist()
    meta = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    meta.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns), meta)
    pq.write_table(
        pa.table({"task_index": list(range(len(TASKS))), "task": list(TASKS)}), root / "meta" / "tasks.parquet"
    )
    return root
