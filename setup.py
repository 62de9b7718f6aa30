"""Installs the one import package, `spinal`, whose layers are the repository's top-level folders.

`spinal/` holds a symlink to each layer folder, so the package is an ordinary directory tree that the
import system, setuptools and static tools (grimp, import-linter) all read the same way.
"""

from setuptools import find_packages, setup

setup(packages=find_packages(include=["spinal", "spinal.*"]))
