"""ament_python package usv_sim."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "usv_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools", "numpy", "PyYAML"],
    extras_require={"test": ["hypothesis", "mcap", "mcap-ros2-support", "pytest"]},
    zip_safe=False,
    maintainer="usv-formation developers",
    maintainer_email="dev@usv-formation.invalid",
    description="Vessel model and RK4, batch simulator, plant node and display builders",
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "plant_node = usv_sim.plant_node:main",
    ]},
)
