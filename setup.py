"""ament_python package flexjoint_ros: `colcon build` or `pip install .[ros]`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "flexjoint_ros"

# The ROS 2 Jazzy client library and messages from PyPI, for a venv without a
# ROS install. In a colcon workspace these come from ROS itself (package.xml).
ROS_WHEELS = [
    "ros-jazzy-rclpy[fastrtps]==7.1.6",
    "ros-jazzy-std-msgs",
    "ros-jazzy-sensor-msgs",
    "ros-jazzy-rosgraph-msgs",
    "ros-jazzy-rcl-interfaces",
    "ros-jazzy-diagnostic-msgs",
    "ros-jazzy-std-srvs",  # the hardware node's ~/clear_fault (Trigger)
]

# pytest-xdist: the suite on every core; hypothesis: the property tests (test/test_properties.py)
TEST_TOOLS = [
    "pytest>=7",
    "pytest-xdist>=3.5",
    "hypothesis>=6.100",
    "mcap-ros2-support>=0.5",
    "ruff",
    "mypy",
    "websockets>=12",
]

# The docs: Sphinx with MyST Markdown, in the form rosdoc2 expects (docs/conf.py); test_docs.py builds them
DOC_TOOLS = ["sphinx>=7", "myst-parser>=3"]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/foxglove", glob("config/foxglove/*.json")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    python_requires=">=3.10",
    install_requires=[
        "setuptools",
        "numpy>=1.24",
        "scipy>=1.10",
        "matplotlib>=3.6",
        "PyYAML>=6",
        "tqdm>=4.60",
        "rosbags>=0.11,<0.12",
        "mcap>=1.1",
        "threadpoolctl>=3.1",
        # sweep and montecarlo run on dask.distributed: a local cluster or a scheduler's workers
        "dask>=2024.1",
        "distributed>=2024.1",
        # the live view: the Foxglove WebSocket protocol (a Rust core; MIT)
        "foxglove-sdk>=0.30,<0.31",
    ],
    extras_require={
        "ros": ROS_WHEELS,
        "test": [*ROS_WHEELS, *TEST_TOOLS, *DOC_TOOLS],
        "docs": DOC_TOOLS,
        # tools/mutation.py: mutation testing, run by a developer (not part of the test suite)
        "mutation": ["mutmut>=3.2"],
        # benchmarks/bench_core.py compares with python-control when it is installed
        "bench": ["control>=0.10"],
    },
    zip_safe=True,
    maintainer="flexjoint_ros maintainers",
    maintainer_email="maintainers@flexjoint-ros.invalid",
    description="UDE sliding-mode control of the Quanser rotary flexible joint, for ROS 2 Jazzy",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "flexjoint = flexjoint_ros.app.cli:main",
            "plant = flexjoint_ros.nodes.plant_node:main",
            "controller = flexjoint_ros.nodes.controller_node:main",
            "recorder = flexjoint_ros.nodes.recorder_node:main",
            "loop = flexjoint_ros.nodes.loop_node:main",
            "bench = flexjoint_ros.nodes.bench_node:main",
            "live = flexjoint_ros.nodes.live_node:main",
            "hardware = flexjoint_ros.nodes.hardware_node:main",
        ],
    },
)
