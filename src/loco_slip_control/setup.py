"""ament_python build for loco_slip_control; also installs with pip into the project venv."""

from setuptools import find_packages, setup

PACKAGE_NAME = "loco_slip_control"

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
    description="Wheel-slip controller node: computes per-axle torque setpoints from the notch command and the "
    "adhesion estimate.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["loco_slip_control_node = loco_slip_control.node:main"]},
)
