"""ament_python package usv_tools: orchestration, recording, bag tools and the usvf CLI."""
from setuptools import find_packages, setup

PACKAGE = "usv_tools"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["data/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools", "dask", "distributed", "foxglove-sdk", "matplotlib", "mcap", "mcap-ros2-support",
                      "numpy", "PyYAML"],
    extras_require={"test": ["hypothesis", "pytest", "rosbags"]},
    zip_safe=False,
    maintainer="usv-formation developers",
    maintainer_email="dev@usv-formation.invalid",
    description="usvf: orchestrator, hosts, recorder, rosbag2 MCAP I/O, replay, analysis, report, compare, export",
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "usvf = usv_tools.cli:main",
        "usvf_host = usv_tools.hosts:main",
        "recorder = usv_tools.recorder_node:main",
    ]},
)
