"""Evaluation reports: tables (CSV, JSON, Markdown, LaTeX) and figures (PNG, SVG, HTML)."""

from guider_viz.report.writer import write_report

__all__ = ["write_report"]
