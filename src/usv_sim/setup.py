"""ament_python package usv_sim."""
from setuptools import find_packages, setup

PACKAGE = "usv_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["scenarios/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/scenarios", ["usv_sim/scenarios/default.yaml", "usv_sim/scenarios/paper.yaml"]),
    ],
    install_requires=["setuptools", "numpy", "pyyaml", "matplotlib"],
    zip_safe=False,
    maintainer="usv-formation developers",
    maintainer_email="dev@usv-formation.invalid",
    description="Plant simulator, scenarios, batch simulator, metrics and the usvf CLI",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": [
        "usvf = usv_sim.cli:main",
        "plant_node = usv_sim.plant_node:main",
        "usvf_host = usv_sim.hosts:main",
    ]},
)
