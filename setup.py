"""Package discovery that pyproject.toml cannot express.

``[tool.setuptools.packages] find`` is not ``package-dir``-aware (pypa/setuptools#5145):
it never finds the top-level ``resources/`` folder that ``package-dir`` maps to
``wingdigitizer.resources``, so the wheel shipped without icons. Everything else is in
pyproject.toml.
"""

from setuptools import find_packages, setup

setup(packages=find_packages(include=["wingdigitizer*"]) + ["wingdigitizer.resources"])
