"""ament_python build for loco_ros; also installs with pip into the project venv."""

from setuptools import find_packages, setup

PACKAGE_NAME = "loco_ros"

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
    description="ROS-side code shared by the locomotive wheel-slip nodes: node helpers, QoS profiles, the "
    "intra-process bus, the recorder and the component container.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": ["loco_recorder = loco_ros.recorder:main", "loco_container = loco_ros.container:main"]
    },
)
