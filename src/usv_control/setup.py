"""ament_python package usv_control."""
from setuptools import find_packages, setup

PACKAGE = "usv_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy"],
    extras_require={"test": ["hypothesis", "pytest"]},
    zip_safe=True,
    maintainer="usv-formation developers",
    maintainer_email="dev@usv-formation.invalid",
    description="Adaptive RBF-NN sliding-mode controller with uniform quantizer",
    license="Apache-2.0",
    entry_points={"console_scripts": ["controller_node = usv_control.controller_node:main"]},
)
