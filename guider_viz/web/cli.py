"""``guider-viz serve DIR``: the web app and the 3D dashboard over one folder of recordings and one label store.

The web app listens on 127.0.0.1 unless --host says otherwise; off loopback it
needs an access token (generated and printed when --token is not given). The
3D dashboard stays on 127.0.0.1 whatever --host is; it admits loopback names and
its own page only, and the same token when there is one (the web app's cookie
or ``?token=``; see :mod:`guider_viz.dashboard.guard`).
"""

from __future__ import annotations

import argparse
import socket
from pathlib import Path
from urllib.parse import quote, urlsplit

from guider_viz.errors import GuiderVizError, RecordingError

LOOPBACK = "127.0.0.1"


def _url(host: str, port: int, token: str | None = None, scheme: str = "http") -> str:
    if host in ("0.0.0.0", "::", ""):  # listening on every address: print one a browser can open
        host = socket.gethostname()
    name = f"[{host}]" if ":" in host else host
    return f"{scheme}://{name}:{port}/" + (f"?token={quote(token)}" if token else "")


def serve(
    folder: Path,
    host: str = LOOPBACK,
    port: int = 8000,
    viser_port: int = 8080,
    token: str | None = None,
    db: Path | None = None,
    ssl_certfile: Path | None = None,
    ssl_keyfile: Path | None = None,
    config: Path | None = None,
) -> int:
    """Start the 3D dashboard (in the background) and the web app (until interrupted) over one workspace
    (settings from ``config``, else the guider-viz.toml in ``folder``); returns the exit code."""
    import uvicorn

    from guider_viz.annotations.location import default_db_path
    from guider_viz.config import find_config
    from guider_viz.dashboard.app import Dashboard, workspace_options
    from guider_viz.intent import ESTIMATOR_NAMES
    from guider_viz.recording import find_recordings
    from guider_viz.web.app import create_app
    from guider_viz.web.security import access_token, is_loopback
    from guider_viz.workspace import Workspace

    if (ssl_certfile is None) != (ssl_keyfile is None):
        raise GuiderVizError("TLS needs both --ssl-certfile and --ssl-keyfile")
    if not folder.is_dir():
        raise RecordingError(folder, "not a folder of recordings")
    paths = find_recordings(folder)
    if not paths:
        raise GuiderVizError(f"{folder}: no recordings found (rosbag2 folders or .mcap, .bag, .db3 files)")
    try:
        token = access_token(host, token)
    except ValueError as exc:
        raise GuiderVizError(str(exc)) from None
    db = db or default_db_path([folder])
    workspace = Workspace.open(paths, config or find_config([folder, *paths]), db, estimators=ESTIMATOR_NAMES)
    dashboard_host = host if is_loopback(host) else LOOPBACK
    dashboard = Dashboard(paths, workspace_options(workspace, dashboard_host, viser_port, token))
    try:
        app = create_app(
            folder, token=token, dashboard_url=dashboard.url, tls=ssl_certfile is not None, workspace=workspace
        )
        print(f"{len(paths)} recordings in {folder}; labels in {db}")
        print(f"web app:      {_url(host, port, token, 'https' if ssl_certfile else 'http')}")
        dashboard_port = urlsplit(dashboard.url).port or viser_port
        print(f"3D dashboard: {_url(dashboard_host, dashboard_port, token)}")
        if not is_loopback(host):
            print(
                f"  the 3D dashboard stays on {LOOPBACK}; from another machine: "
                f"ssh -L {dashboard_port}:{LOOPBACK}:{dashboard_port} <this host>"
            )
        if not is_loopback(host) and ssl_certfile is None:
            print(
                "  no TLS: the token crosses the network in clear; give --ssl-certfile/--ssl-keyfile, or serve behind "
                "a reverse proxy with TLS that marks the guider_viz_token cookie Secure"
            )
        uvicorn.Server(
            uvicorn.Config(
                app, host=host, port=port, log_level="warning", ssl_certfile=ssl_certfile, ssl_keyfile=ssl_keyfile
            )
        ).run()
    finally:
        dashboard.stop()
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    return serve(
        args.folder,
        args.host,
        args.port,
        args.viser_port,
        args.token,
        args.db,
        args.ssl_certfile,
        args.ssl_keyfile,
        args.config,
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``serve`` command to a parser's subcommands."""
    p = subparsers.add_parser(
        "serve", help="browse trials, labels, metrics and reports in a web app, with the 3D dashboard"
    )
    p.add_argument("folder", type=Path, metavar="DIR", help="folder of recordings")
    p.add_argument(
        "--host", default=LOOPBACK, help="address of the web app (default 127.0.0.1; any other needs a token)"
    )
    p.add_argument("--port", type=int, default=8000, help="port of the web app (default 8000)")
    p.add_argument("--viser-port", type=int, default=8080, help="port of the 3D dashboard (default 8080)")
    p.add_argument("--token", help="access token (default: none on loopback, else a random one, printed)")
    p.add_argument("--db", type=Path, help="label database (default: labels.sqlite in DIR)")
    p.add_argument(
        "--config",
        type=Path,
        help="TOML with [topics], [recording], [perception], [intent] sections (default: guider-viz.toml in DIR)",
    )
    p.add_argument("--ssl-certfile", type=Path, help="serve the web app over HTTPS with this certificate (PEM)")
    p.add_argument("--ssl-keyfile", type=Path, help="the certificate's private key (PEM)")
    p.set_defaults(func=cmd_serve)
