"""Where the web app's templates (``web/``) and assets (``static/``) are, and the Jinja2 environment.

In a source checkout they are the repository's top-level ``web/`` and ``static/`` folders; an
installed wheel carries the same files as the packages ``guider_viz.site_web`` and
``guider_viz.site_static`` (see setup.py).
"""

from __future__ import annotations

from importlib.util import find_spec
from pathlib import Path

from fastapi.templating import Jinja2Templates

_CHECKOUT_ROOT = Path(__file__).resolve().parents[2]


def _site_folder(package: str, checkout_folder: str) -> Path:
    """The installed package's folder when it has one, else the checkout's folder."""
    spec = find_spec(package)
    for location in (spec.submodule_search_locations or []) if spec is not None else []:
        if Path(location).is_dir():
            return Path(location)
    return _CHECKOUT_ROOT / checkout_folder


WEB_DIR = _site_folder("guider_viz.site_web", "web")
STATIC_DIR = _site_folder("guider_viz.site_static", "static")

templates = Jinja2Templates(directory=WEB_DIR)
