"""Package layout that pyproject.toml cannot express: the web app's templates (``web/``) and assets
(``static/``) stay at the top of the repository and ship inside the wheel as ``guider_viz.site_web``
and ``guider_viz.site_static``. Package data is listed here too (setuptools
takes it from one place), and so are the data-only folders inside the package (the scenario
files): a folder without ``__init__.py`` is a package setuptools must be told about. Everything
else is configured in pyproject.toml."""

from setuptools import find_packages, setup

SITE_FOLDERS = {"guider_viz.site_web": "web", "guider_viz.site_static": "static"}
DATA_PACKAGES = {"guider_viz.sim.scenarios": ["*.toml"]}

setup(
    packages=find_packages(include=["guider_viz", "guider_viz.*"]) + list(DATA_PACKAGES) + list(SITE_FOLDERS),
    package_dir=SITE_FOLDERS,
    package_data={"guider_viz": ["py.typed"], **DATA_PACKAGES, **{name: ["*"] for name in SITE_FOLDERS}},
)
