"""Package layout that pyproject.toml cannot express: the web app's templates (``web/``) and assets
(``static/``) stay at the top of the repository and ship inside the wheel as ``guider_viz.site_web``
and ``guider_viz.site_static``. Package data is listed here too (setuptools
takes it from one place). Everything else is configured in pyproject.toml."""

from setuptools import find_packages, setup

SITE_FOLDERS = {"guider_viz.site_web": "web", "guider_viz.site_static": "static"}

setup(
    packages=find_packages(include=["guider_viz", "guider_viz.*"]) + list(SITE_FOLDERS),
    package_dir=SITE_FOLDERS,
    package_data={"guider_viz": ["py.typed", "sim/scenarios/*.toml"], **{name: ["*"] for name in SITE_FOLDERS}},
)
