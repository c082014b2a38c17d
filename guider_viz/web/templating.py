"""Where the web app's templates (``web/``) and assets (``static/``) are, and the Jinja2 environment."""

from __future__ import annotations

from pathlib import Path

from fastapi.templating import Jinja2Templates

_PROJECT_ROOT = Path(__file__).resolve().parents[2]
WEB_DIR = _PROJECT_ROOT / "web"
STATIC_DIR = _PROJECT_ROOT / "static"

templates = Jinja2Templates(directory=WEB_DIR)
