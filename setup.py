"""ament_python package osiris_ros: `colcon build`, then `ros2 run osiris_ros <node>`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "osiris_ros"

# executable -> "module:function"; every node also runs as `python -m <module>`.
NODES = {
    "keyframe_node": "osiris_ros.nodes.keyframe_node:main",
    "depth_node": "osiris_ros.nodes.depth_node:main",
    "segmentation_node": "osiris_ros.nodes.segmentation_node:main",
    "mapping_node": "osiris_ros.nodes.mapping_node:main",
    "clustering_node": "osiris_ros.nodes.clustering_node:main",
    "scene_graph_node": "osiris_ros.nodes.scene_graph_node:main",
    "bag_player": "osiris_ros.nodes.bag_player:main",
    "composed": "osiris_ros.nodes.composed:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "scripts"]),
    package_data={"osiris_ros.graph": ["schema/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml") + glob("config/*.rviz")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config/farms", glob("config/farms/*.yaml")),
        (f"share/{PACKAGE}/models", glob("models/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Osiris developers",
    maintainer_email="osiris@example.com",
    description="Six-layer 3D scene graphs of row-crop farms from stereo (Osiris, Mukuddem & Amayo)",
    license="Apache-2.0",
    tests_require=["pytest"],
    extras_require={"train": ["torch>=2.9", "onnx", "onnxscript"]},
    entry_points={"console_scripts": [f"{exe} = {target}" for exe, target in NODES.items()]},
)
