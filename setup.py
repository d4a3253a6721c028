"""Package layout (everything else is in pyproject.toml).

One import namespace, ``anycontact``. The layers stay top-level folders of the repository and are
mapped in here: ``common/`` -> ``anycontact.common``, ``hal/`` -> ``anycontact.hal``,
``services/`` -> ``anycontact.services``, ``deploy/`` -> ``anycontact.deploy`` (the shipped
profiles, KRL, calibration, Zenoh and systemd files as package data); ``anycontact/`` holds
the command and the tools. Every sub-package below those folders is found automatically, and so is
every data folder (``common/robots``, ``deploy/profiles``, ...): they are namespace packages to
setuptools, which warns about (and will stop shipping) data folders missing from ``packages``.
"""

from setuptools import find_namespace_packages, setup

ROOTS = {"anycontact": "anycontact", "anycontact.common": "common", "anycontact.hal": "hal",
         "anycontact.services": "services", "anycontact.deploy": "deploy"}

packages: list[str] = []
for package, folder in ROOTS.items():
    packages.append(package)
    packages += [f"{package}.{sub}" for sub in find_namespace_packages(folder, exclude=["*__pycache__*"])]

setup(packages=packages, package_dir=dict(ROOTS))
