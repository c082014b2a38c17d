"""The web app of ``guider-viz serve``: a trial browser, a REST API for labels and evaluations, report downloads.

The app factory is :func:`guider_viz.web.app.create_app`; the command is :mod:`guider_viz.web.cli`, which
imports the app (FastAPI, the evaluation) only when it runs, so registering it keeps ``guider-viz`` fast.
"""
