"""An on-disk cache of replayed steps, keyed by the recording's content and the configuration.

A key is (recording fingerprint, a hash of every setting that changes the
result, the step's trigger time). Values are pickled and zlib-compressed,
written to a temporary file and renamed, so a crash never leaves a half entry;
an unreadable entry counts as a miss.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
import pickle
import zlib
from pathlib import Path
from typing import Any

from guider_viz import __version__

#: Bump when the cached records change shape.
CACHE_FORMAT = 2


def default_cache_dir() -> Path:
    """Where replayed steps are cached: $GUIDER_VIZ_CACHE, else the XDG cache folder."""
    if os.environ.get("GUIDER_VIZ_CACHE"):
        return Path(os.environ["GUIDER_VIZ_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "guider-viz"


def plain_value(value: Any) -> Any:
    """``value`` (frozen dataclasses, enums, mappings, sequences, paths) as plain JSON-ready values."""
    if dataclasses.is_dataclass(value):
        return {f.name: plain_value(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, dict) or hasattr(value, "items"):
        return {str(k): plain_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_value(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def config_hash(*parts: Any) -> str:
    """A stable hash of configuration records (frozen dataclasses, enums, plain values) and the code version."""
    text = json.dumps([CACHE_FORMAT, __version__, [plain_value(p) for p in parts]], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


class ResultCache:
    """Files under ``root/<fingerprint>/<config hash>/``; ``enabled=False`` makes every lookup a miss."""

    def __init__(self, root: Path, enabled: bool = True) -> None:
        self.root = Path(root)
        self.enabled = enabled

    def _path(self, fingerprint: str, config: str, name: str) -> Path:
        return self.root / fingerprint / config / f"{name}.pkl.z"

    def get(self, fingerprint: str, config: str, name: str) -> Any | None:
        if not self.enabled:
            return None
        path = self._path(fingerprint, config, name)
        try:
            return pickle.loads(zlib.decompress(path.read_bytes()))
        except (OSError, zlib.error, pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError):
            return None

    def put(self, fingerprint: str, config: str, name: str, value: Any) -> None:
        if not self.enabled:
            return
        path = self._path(fingerprint, config, name)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(zlib.compress(pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL), 3))
        tmp.replace(path)
