"""Package discovery that pyproject.toml cannot express.

``[tool.setuptools.packages] find`` is not ``package-dir``-aware (pypa/setuptools#5145):
it never finds the top-level ``resources/`` folder that ``package-dir`` maps to
``wingdigitizer.resources``, so the wheel shipped without icons. Its subfolders (icons,
wings, templates, ...) are data-only packages of their own, listed here too, so that
setuptools neither warns about nor drops them. Everything else is in pyproject.toml.
"""

import os

from setuptools import find_packages, setup

HERE = os.path.dirname(os.path.abspath(__file__))
RESOURCES = ["wingdigitizer.resources"]
for folder, dirs, _files in sorted(os.walk(os.path.join(HERE, "resources"))):
    dirs[:] = sorted(d for d in dirs if not d.startswith((".", "__")))
    rel = os.path.relpath(folder, os.path.join(HERE, "resources"))
    if rel != ".":
        RESOURCES.append("wingdigitizer.resources." + rel.replace(os.sep, "."))

setup(
    packages=find_packages(include=["wingdigitizer*"]) + RESOURCES,
    package_data={"wingdigitizer": ["py.typed"], **{name: ["*"] for name in RESOURCES}},
)
