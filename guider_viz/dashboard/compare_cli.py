"""The ``compare`` command of ``guider-viz`` (the viser app is imported only when it runs)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    """The ``compare`` command of ``guider-viz``."""
    parser = sub.add_parser(
        "compare",
        help="two steps side by side in lock-step: two trials, or one under two estimators (viser, in the browser)",
    )
    parser.add_argument(
        "steps", nargs=2, metavar="RECORDING[:STEP]", help="a recording and its step (1-based, default 1)"
    )
    parser.add_argument("--estimator", help="one estimator for both sides or E1,E2 (default: guider)")
    parser.add_argument("--host", default="127.0.0.1", help="listen address (loopback only)")
    parser.add_argument("--port", type=int, default=8090)
    parser.add_argument("--db", type=Path, help="label database (default: labels.sqlite beside the recordings)")
    parser.add_argument(
        "--config",
        type=Path,
        help="TOML with [perception], [intent], [recording] sections (default: guider-viz.toml beside the recordings)",
    )
    parser.add_argument("--no-cache", action="store_true", help="recompute replays instead of using the cache")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Serve the comparison until interrupted."""
    from guider_viz.cache import default_cache_dir
    from guider_viz.dashboard.app import check_loopback, dashboard_options
    from guider_viz.dashboard.compare import NAMES, Compare, parse_sides

    check_loopback(args.host)  # before anything is loaded
    sides = parse_sides(args.steps, args.estimator)
    paths = list(dict.fromkeys(s.path for s in sides))
    options = dashboard_options(
        paths, args.host, args.port, args.config, args.db, None if args.no_cache else default_cache_dir()
    )
    compare = Compare(sides, options)
    print(
        f"guider-viz compare on {compare.url}: "
        + " | ".join(f"{n}: {s.path.name} step {s.step} ({s.estimator})" for n, s in zip(NAMES, sides))
        + "; Ctrl+C stops it"
    )
    compare.serve_until_interrupted()
