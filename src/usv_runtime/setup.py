"""ament_python package usv_runtime: the node runtime shared by every node."""
from setuptools import find_packages, setup

PACKAGE = "usv_runtime"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest", "PyYAML"]},
    zip_safe=True,
    maintainer="usv-formation developers",
    maintainer_email="dev@usv-formation.invalid",
    description="One rclpy node runtime: base node, parameters with descriptors, QoS profiles, lockstep inbox, spin, main",
    license="Apache-2.0",
)
