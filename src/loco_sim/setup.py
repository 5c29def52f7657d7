"""ament_python build for loco_sim; also installs with pip into the project venv."""

from setuptools import find_packages, setup

PACKAGE_NAME = "loco_sim"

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
    description="Locomotive simulator node: stands in for the PCC (motor feedback, radar, IMU, /clock) and publishes "
    "ground truth.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": ["loco_sim_node = loco_sim.node:main", "loco_pcc_emulator = loco_sim.pcc_emulator:main"]
    },
)
