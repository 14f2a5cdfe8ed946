"""ament_python package usv_guidance."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "usv_guidance"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools", "PyYAML"],
    extras_require={"test": ["hypothesis", "numpy", "pytest"]},
    zip_safe=True,
    maintainer="usv-formation developers",
    maintainer_email="dev@usv-formation.invalid",
    description="Distributed kinematic guidance law with improved APF repulsion",
    license="Apache-2.0",
    entry_points={"console_scripts": ["guidance_node = usv_guidance.guidance_node:main"]},
)
