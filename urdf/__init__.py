"""The URDFs and sidecars fdo-pin ships, installed as the package ``fdo_pin.urdf`` (data only).

This folder stays at the top of the repository; ``pyproject.toml`` maps it into the package
(``[tool.setuptools.package-dir]``), and this file makes it a regular package so that the mapping
also holds in an editable install. Code finds the files with :func:`fdo_pin.catalog.shipped_urdf_dir`.
"""
