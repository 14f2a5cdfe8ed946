"""ament_python package usv_core: the pure core (no rclpy)."""
from setuptools import find_packages, setup

PACKAGE = "usv_core"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["scenarios/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/scenarios", [f"usv_core/scenarios/{n}.yaml"
                                        for n in ("default", "paper", "ring20", "wedge50", "grid200", "ring7",
                                                  "headon", "crossing", "meeting")]),
    ],
    install_requires=["setuptools", "numpy", "PyYAML"],
    extras_require={"test": ["hypothesis", "pytest"]},
    zip_safe=False,
    maintainer="usv-formation developers",
    maintainer_email="dev@usv-formation.invalid",
    description="Pure core: protocol names, QoS as data, exit codes, scenario schema and validation, parameter codec",
    license="Apache-2.0",
)
