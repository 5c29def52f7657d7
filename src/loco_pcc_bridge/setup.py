"""ament_python build for loco_pcc_bridge; also installs with pip into the project venv."""

from setuptools import find_packages, setup

PACKAGE_NAME = "loco_pcc_bridge"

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
    description="PCC bridge: TRDP-format process-data telegrams over UDP between the locomotive's power converter "
    "cubicle and the ROS 2 graph.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": ["loco_pcc_bridge_node = loco_pcc_bridge.node:main"]},
)
