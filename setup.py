import re
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "dels3d_ros"
# Node executables: installed where `ros2 run dels3d_ros <name>` looks (<prefix>/lib/dels3d_ros/).
NODES = {
    "map_server": "dels3d_ros.nodes.map_server:main",
    "renderer": "dels3d_ros.nodes.renderer:main",
    "bag_replay": "dels3d_ros.nodes.bag_replay:main",
    "recorder": "dels3d_ros.nodes.recorder:main",
    "image_relay": "dels3d_ros.nodes.image_relay:main",
    "pose_cnn": "dels3d_ros.nodes.pose_cnn:main",
    "pose_gru": "dels3d_ros.nodes.pose_gru:main",
    "segmenter": "dels3d_ros.nodes.segmenter:main",
    "viewer": "dels3d_ros.nodes.viewer:main",
}

setup(
    name=PACKAGE,
    # package.xml's, which CHANGELOG.rst follows
    version=re.search(r"<version>([^<]+)</version>", Path("package.xml").read_text()).group(1),
    packages=find_packages(include=[PACKAGE, PACKAGE + ".*"]),
    package_data={PACKAGE + ".nodes": ["fastdds.xml", "fastdds_large_images.xml", "foxglove_layout.json"],
                  PACKAGE: ["weights/*.safetensors", "weights/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/params", glob("params/*.yaml")),
    ],
    python_requires=">=3.11",
    zip_safe=True,
    maintainer="dels3d developers",
    maintainer_email="dels3d@example.com",
    description="DeLS-3D localization and segmentation against a semantic 3D map, as ROS 2 nodes",
    license="Apache-2.0",
    entry_points={
        "console_scripts": ["dels3d = dels3d_ros.cli.main:main"]
        + [f"{name} = {target}" for name, target in NODES.items()],
    },
)
