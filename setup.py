"""ament_python package dar_aifo: AIFO-FTSMC (Tuan & Ha, Robotica 2024) for a dual-arm robot."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "dar_aifo"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    package_data={"dar_control": ["config/*.yaml", "fastdds_udp_loopback.xml"]},
    include_package_data=True,
    python_requires=">=3.10",
    install_requires=[
        "numpy>=1.24",
        "numba>=0.59",
        "scipy>=1.10",
        "PyYAML>=6.0",
        "mcap>=1.1",
        "rosbags>=0.10",
        "pyserial>=3.5",
        "matplotlib>=3.7",
        "tqdm>=4.60",
        "threadpoolctl>=3.1",
        "optuna>=4.0",          # dar-tune
        "cmaes>=0.10",          # dar-tune --sampler cmaes
    ],
    extras_require={
        # PyPI builds of ROS 2 Jazzy. Kept out of install_requires so that a
        # system ROS install (apt / colcon) is never shadowed.
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
        "test": ["pytest>=7", "hypothesis>=6.80", "pytest-timeout>=2.1"],
    },
    zip_safe=True,
    maintainer="dar_aifo developers",
    maintainer_email="dev@dar-aifo.invalid",
    description="AIFO-FTSMC fault-tolerant control of a dual-arm robot: simulation, myRIO hardware bridge, MCAP recording",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dar-sim = dar_sim.cli:main",
            "dar-bench = dar_sim.bench.cli:main",
            "dar-ablation = dar_sim.ablation:main",
            "dar-tune = dar_sim.tune.cli:main",
            "dar-compare = dar_sim.compare:main",
            "dar-bag-recover = dar_control.recording.recover:main",
            # ROS 2 nodes: `ros2 run dar_aifo <name>` finds these in lib/dar_aifo
            "trajectory_planner = dar_control.nodes.trajectory_planner:main",
            "controller = dar_control.nodes.controller:main",
            "fault_injector = dar_sim.nodes.fault_injector:main",
            "plant = dar_sim.nodes.plant:main",
            "recorder = dar_control.nodes.recorder:main",
            "myrio_bridge = dar_control.hardware.bridge_node:main",
            "dar-myrio-emulator = dar_sim.myrio.emulator:main",
            "dar-analyze = dar_control.analysis.cli:main",
            "dar-play = dar_control.nodes.player:main",
            "player = dar_control.nodes.player:main",
        ],
    },
)
