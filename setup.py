"""ament_python package that also installs with pip (see README)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "sginit_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Monocular dense visual odometry for ROS 2 initialised from self-supervised priors",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(exclude=["test", "test.*", "bench", "bench.*"]),
    package_data={PACKAGE: ["assets/*", "models/*.pt"]},  # the shipped demo priors
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    # Dependencies are pinned in requirements.txt (pip) or come from rosdep (colcon).
    install_requires=[],
    zip_safe=True,
    entry_points={
        "console_scripts": [
            f"vo_node = {PACKAGE}.ros.vo_node:main",
            f"sginit = {PACKAGE}.cli:main",
        ],
    },
)
