"""Only what pyproject.toml cannot say: the explorer/ folder installs as the package ``colonslam_explorer``.

A top-level package named ``explorer`` would collide with any other project's; the folder keeps
its short name in the repository. Tests, benchmarks and documentation tools (tests/, bench/,
tools/) are not installed.
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["colonslam", "colonslam.*"]), "colonslam_explorer"],
    package_dir={"colonslam_explorer": "explorer"},
    package_data={"colonslam_explorer": ["snapshot_template.html"]},
)
