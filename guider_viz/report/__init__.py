"""Evaluation reports: tables (CSV, JSON, Markdown, LaTeX) and figures (PNG, SVG, HTML)."""

from guider_viz.report.writer import figure_count, write_report

__all__ = ["figure_count", "write_report"]
