"""Package discovery for the requested layout.

The repository keeps ``ui/``, ``drivers/``, ``calibration/`` and ``assets/`` at its root, but only
``sinref_app`` may be an installed top-level import name (PyPI already has a ``drivers``), so each of
those directories is mapped to a ``sinref_app.<name>`` subpackage (STYLE.md section 3, column A).
Everything else lives in pyproject.toml.
"""

from setuptools import find_packages, setup

MAPPED_DIRS = ("ui", "drivers", "calibration", "assets")

packages = find_packages(include=["sinref_app", "sinref_app.*"])
package_dir = {"sinref_app": "sinref_app"}
for directory in MAPPED_DIRS:
    packages.append(f"sinref_app.{directory}")
    packages += [f"sinref_app.{directory}.{sub}" for sub in find_packages(directory)]
    package_dir[f"sinref_app.{directory}"] = directory

setup(packages=packages, package_dir=package_dir)
