"""Export files appear whole or not at all: written to a temporary file beside ``out``, then renamed."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from guider_viz.errors import GuiderVizError


@contextmanager
def atomic_output(out: Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``out``. An OSError becomes a GuiderVizError
    naming ``out``; the temporary file never outlives the block."""
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp{out.suffix}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        os.replace(tmp, out)
    except OSError as exc:
        raise GuiderVizError(f"{out}: cannot write the export: {exc.strerror or exc}") from None
    finally:
        tmp.unlink(missing_ok=True)
