"""The one thing pyproject.toml cannot say: the packages are found (so a new subpackage
ships without being listed) *and* the top-level resources/ folder is one more of them,
editor.resources, whose files are package data read through importlib.resources.
Everything else is in pyproject.toml."""

from setuptools import find_packages, setup

setup(packages=[*find_packages(include=["editor", "editor.*"]), "editor.resources"],
      package_dir={"editor.resources": "resources"})
