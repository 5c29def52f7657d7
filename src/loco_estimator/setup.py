"""ament_python build for loco_estimator; also installs with pip into the project venv."""

from setuptools import find_packages, setup

PACKAGE_NAME = "loco_estimator"

setup(
    name=PACKAGE_NAME,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE_NAME]),
        ("share/" + PACKAGE_NAME, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="loco-slip maintainers",
    maintainer_email="maintainers@loco-slip.dev",
    description="Adhesion estimator node: estimates velocity, rail angle and per-axle adhesion from motor feedback, "
    "radar and IMU.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["loco_estimator_node = loco_estimator.node:main"]},
)
