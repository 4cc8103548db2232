"""The Osiris pipeline as data: which executables run, with which parameters, on which topics.

One description feeds both ways of starting the pipeline, so they cannot drift apart:
``scripts/launch.py`` (our launcher, no ROS ``launch`` package needed) and ``launch/osiris.launch.py``
(``ros2 launch`` on a full Jazzy install). ``test/test_launch_file.py`` checks the launch file
against this module.

The pipeline (docs/architecture.md)::

    bag_player -> keyframe_node -> depth_node + segmentation_node -> mapping_node
               -> clustering_node -> scene_graph_node

Parameters come from ``config/osiris.yaml`` plus a small overrides document made here from the run's
options (:func:`overrides`): the backends, the bag, lock-step or rate, the output files. It is written
as a second params file (:func:`write_overrides`) whose ``/**/<node>:`` keys target one node each, so
the same file serves separate processes and one composed process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from osiris_ros import paths
from osiris_ros.nodes.topics import DEFAULTS as STREAMS

PACKAGE = paths.PACKAGE


@dataclass(frozen=True)
class NodeSpec:
    """One node of the pipeline: its name (= executable, = module ``osiris_ros.nodes.<name>``).

    ``per_frame``: the node handles every camera frame (the time-critical path of a live run);
    the others handle keyframes, which queue, and run at a lower CPU priority (:data:`STAGE_NICE`).
    """

    name: str
    role: str
    per_frame: bool = False

    @property
    def executable(self) -> str:
        return self.name

    @property
    def module(self) -> str:
        return f"{PACKAGE}.nodes.{self.name}"


# In data-flow order; started in reverse so that every subscriber exists before its publisher talks.
PIPELINE = (
    NodeSpec("keyframe_node", "stereo visual odometry, keyframes", per_frame=True),
    NodeSpec("depth_node", "depth of each keyframe"),
    NodeSpec("segmentation_node", "semantic classes of each keyframe"),
    NodeSpec("mapping_node", "mesh vertices, places"),
    NodeSpec("clustering_node", "plant objects"),
    NodeSpec("scene_graph_node", "scene graph: lines, rows, sections"),
)
PLAYER = NodeSpec("bag_player", "plays the bag", per_frame=True)
COMPOSED_EXECUTABLE = "composed"
# Niceness added to the keyframe stages (depth, segmentation, mapping, clustering, scene graph): on a
# machine with fewer cores than busy stages, the camera path (player, keyframe_node: every frame,
# 15 per second, a short queue) gets the CPU first and the keyframe stages (a few per second, each
# worth 100-300 ms of work) catch up from their queues in between, so a live run loses no frame
# to a burst of keyframe work. Separate processes only (composed: see nodes/composed.py).
STAGE_NICE = 5

# Backends of the perception nodes, as the nodes declare them. The product's own perception (what a
# user runs on a real ZED bag) is the first of each preference list the node offers; ``ground_truth``
# renders the simulator's exact answer (synthetic runs only: the exact-input reference).
PRODUCT_DEPTH = ("sgbm", "onnx")  # sgbm first: the shipped depth network is still far less accurate
PRODUCT_SEMANTICS = ("learned", "grounded", "vegetation")


def backends(node: str) -> tuple[str, ...]:
    """The choices of ``node``'s ``backend`` parameter, as the node declares it."""
    from osiris_ros.nodes.params_file import node_parameters

    param = next(p for p in node_parameters(node) if p.name == "backend")
    return tuple(param.setting.choices or (param.default,))


DEPTH_BACKENDS = backends("depth_node")
SEMANTICS_BACKENDS = backends("segmentation_node")
DEFAULT_DEPTH = next((b for b in PRODUCT_DEPTH if b in DEPTH_BACKENDS), DEPTH_BACKENDS[0])
DEFAULT_SEMANTICS = next((b for b in PRODUCT_SEMANTICS if b in SEMANTICS_BACKENDS), SEMANTICS_BACKENDS[0])

# Launch arguments shared by scripts/launch.py (as --options) and launch/osiris.launch.py.
LAUNCH_ARGUMENTS = {
    "bag": "bag directory or file to play",
    "out": "output directory (scene_graph.json, mesh, logs)",
    "params": "params file (default: the package's config/osiris.yaml)",
    "rate": "playback rate (ignored in lock-step)",
    "lockstep": "true: each frame waits for the pipeline's odometry (no frame lost)",
    "depth": f"depth backend, one of {DEPTH_BACKENDS}",
    "semantics": f"segmentation backend, one of {SEMANTICS_BACKENDS}",
    "farm_dir": "simulated farm model for the ground_truth backends (default: <bag>/../farm)",
    "compressed": "true: the bag has CompressedImage camera topics (auto in scripts/launch.py)",
    "composed": "true: every node in one process (one executor)",
    "imu": "false: keyframe_node ignores the IMU (zed/zed_node/imu/data; used when it has samples)",
    "remote": "nodes that run on another host, comma-separated (e.g. depth_node,segmentation_node)",
}
# Their defaults, as launch-argument strings.
LAUNCH_DEFAULTS = {
    "bag": "", "out": "osiris_out", "params": "", "rate": "1.0", "lockstep": "false",
    "depth": DEFAULT_DEPTH, "semantics": DEFAULT_SEMANTICS, "farm_dir": "", "compressed": "false",
    "composed": "false", "imu": "true", "remote": "",
}

# Topics the pipeline publishes, by stream (osiris_ros/nodes/topics.py), with their types; the
# launcher's monitor records and counts them under their resolved names (no namespace).
STREAM_TYPES = {
    "odometry": "nav_msgs/msg/Odometry",
    "keyframe_left_image": "sensor_msgs/msg/Image",
    "keyframe_right_image": "sensor_msgs/msg/Image",
    "keyframe_left_camera_info": "sensor_msgs/msg/CameraInfo",
    "keyframe_right_camera_info": "sensor_msgs/msg/CameraInfo",
    "keyframe_pose": "geometry_msgs/msg/PoseStamped",
    "keyframe_depth": "sensor_msgs/msg/Image",
    "keyframe_semantics": "sensor_msgs/msg/Image",
    "mesh_vertices": "sensor_msgs/msg/PointCloud2",
    "mesh": "visualization_msgs/msg/Marker",
    "places": "std_msgs/msg/String",
    "objects": "std_msgs/msg/String",
    "scene_graph": "std_msgs/msg/String",
    "scene_graph_markers": "visualization_msgs/msg/MarkerArray",
}
TOPICS = {f"/{STREAMS[stream]}": msgtype for stream, msgtype in STREAM_TYPES.items() if stream in STREAMS}
LATCHED_TOPICS = ("/osiris/scene_graph", "/osiris/scene_graph/markers")

# Per keyframe: what each stage needs (topics whose stamps must all have arrived) and what it makes.
# "frames" is the camera input (every frame of the bag), the rest are keyframe stamps.
STAGE_INPUTS = {
    "keyframe_node": ("frames",),
    "depth_node": ("/osiris/keyframe/pose",),
    "segmentation_node": ("/osiris/keyframe/pose",),
    "mapping_node": ("/osiris/keyframe/depth", "/osiris/keyframe/semantics"),
    "clustering_node": ("/osiris/mesh/updated_vertices",),
    "scene_graph_node": ("/osiris/objects", "/osiris/places"),
}
STAGE_OUTPUTS = {
    "keyframe_node": "/osiris/keyframe/pose",
    "depth_node": "/osiris/keyframe/depth",
    "segmentation_node": "/osiris/keyframe/semantics",
    "mapping_node": "/osiris/mesh/updated_vertices",
    "clustering_node": "/osiris/objects",
    "scene_graph_node": "/osiris/scene_graph",
}


@dataclass
class RunOptions:
    """What a run of the pipeline is asked to do (the launcher's command line / launch arguments)."""

    bag: str
    out: str
    lockstep: bool = False
    rate: float = 1.0
    depth: str = DEFAULT_DEPTH
    semantics: str = DEFAULT_SEMANTICS
    farm_dir: str = ""
    compressed: bool = False
    composed: bool = False
    imu: bool = True  # keyframe_node's imu.enabled: the IMU's gravity keeps the VO's roll and pitch
    remote: tuple[str, ...] = ()  # pipeline nodes started elsewhere (another host), not by this run
    extra: dict[str, dict[str, Any]] = field(default_factory=dict)  # more per-node parameters

    def __post_init__(self) -> None:
        if self.depth not in DEPTH_BACKENDS:
            raise ValueError(f"depth backend {self.depth!r}: expected one of {DEPTH_BACKENDS}")
        if self.semantics not in SEMANTICS_BACKENDS:
            raise ValueError(f"semantics backend {self.semantics!r}: expected one of {SEMANTICS_BACKENDS}")
        unknown = set(self.remote) - {n.name for n in PIPELINE}
        if unknown:
            names = [n.name for n in PIPELINE]
            raise ValueError(f"remote nodes {sorted(unknown)}: expected pipeline nodes of {names}")
        self.remote = tuple(self.remote)
        if not self.lockstep and not self.rate > 0:
            raise ValueError(f"rate {self.rate}: expected a playback rate > 0 (or lock-step)")

    @property
    def uses_ground_truth(self) -> bool:
        return "ground_truth" in (self.depth, self.semantics)


def node_list(text: str) -> tuple[str, ...]:
    """Node names from a comma-separated list (``--remote``, ``remote:=``); blanks ignored."""
    return tuple(n.strip() for n in text.split(",") if n.strip())


def parse_params(texts: list[str]) -> dict[str, dict[str, Any]]:
    """``-p NODE:NAME:=VALUE`` arguments (values parsed as YAML) -> ``RunOptions.extra``."""
    extra: dict[str, dict[str, Any]] = {}
    for text in texts:
        head, sep, value = text.partition(":=")
        node, colon, name = head.partition(":")
        if not sep or not colon or not node or not name:
            raise ValueError(f"-p {text!r}: expected NODE:NAME:=VALUE")
        extra.setdefault(node, {})[name] = yaml.safe_load(value)
    return extra


def _flag(text: str, name: str) -> bool:
    value = str(text).strip().lower()
    if value not in ("true", "false", "1", "0"):
        raise ValueError(f"launch argument {name}:={text!r}: expected true or false")
    return value in ("true", "1")


def options_from_arguments(arguments: dict[str, str]) -> RunOptions:
    """Launch arguments (strings, as ``ros2 launch`` gives them) -> RunOptions."""
    unknown = set(arguments) - set(LAUNCH_ARGUMENTS)
    if unknown:
        raise ValueError(f"unknown launch arguments {sorted(unknown)}; expected {sorted(LAUNCH_ARGUMENTS)}")
    a = {**LAUNCH_DEFAULTS, **arguments}
    if not a["bag"]:
        raise ValueError("launch argument bag:=PATH (the bag to play) is required")
    try:
        rate = float(a["rate"])
    except ValueError:
        raise ValueError(f"launch argument rate:={a['rate']!r}: expected a number") from None
    return RunOptions(bag=a["bag"], out=a["out"], lockstep=_flag(a["lockstep"], "lockstep"), rate=rate,
                      depth=a["depth"], semantics=a["semantics"], farm_dir=a["farm_dir"],
                      compressed=_flag(a["compressed"], "compressed"),
                      composed=_flag(a["composed"], "composed"), imu=_flag(a["imu"], "imu"),
                      remote=node_list(a["remote"]))


@dataclass(frozen=True)
class ProcessSpec:
    """One process to start: executable (``ros2 run osiris_ros <executable>``), module (``python -m``),
    its own arguments (the node names of a composed process), its node name (None if composed) and
    the niceness it starts with (``nice -n``)."""

    executable: str
    module: str
    arguments: tuple[str, ...] = ()
    name: str | None = None
    nice: int = 0

    @property
    def label(self) -> str:
        return self.name or self.executable

    @property
    def prefix(self) -> str | None:
        """The command prefix that starts it with its niceness (``ros2 launch``'s ``prefix``)."""
        return f"nice -n {self.nice}" if self.nice else None


def processes(composed: bool, with_player: bool = True, remote: tuple[str, ...] = (),
              stage_nice: int = STAGE_NICE) -> list[ProcessSpec]:
    """The processes of a run, in start order: downstream nodes first (or the six composed in one
    process), the bag player last in its own process (it stands for the camera driver); no player
    for a live camera; none for the ``remote`` nodes (they run on another host). Keyframe stages'
    processes get ``stage_nice``."""
    nodes = [n for n in reversed(PIPELINE) if n.name not in remote]
    if composed:
        specs = [ProcessSpec(COMPOSED_EXECUTABLE, f"{PACKAGE}.nodes.{COMPOSED_EXECUTABLE}",
                             tuple(n.name for n in nodes))]
    else:
        specs = [ProcessSpec(n.executable, n.module, (), n.name, 0 if n.per_frame else stage_nice)
                 for n in nodes]
    if with_player:
        specs.append(ProcessSpec(PLAYER.executable, PLAYER.module, (), PLAYER.name))
    return specs


def params_files(opts: RunOptions, params: str | Path | None = None) -> list[Path]:
    """The params files of every process: the main one, then this run's overrides (OUT/launch_params.yaml)."""
    main = Path(params) if params else default_params_file()
    if not main.is_file():
        raise ValueError(f"params file {main} does not exist")
    return [main, write_overrides(opts, Path(opts.out) / "launch_params.yaml")]


def default_farm_dir(bag: str | Path) -> str:
    """A synthetic run keeps its farm model beside its bag (``RUN/bag``, ``RUN/farm``)."""
    candidate = Path(bag).resolve().parent / "farm"
    return str(candidate) if candidate.is_dir() else ""


def scene_graph_path(out: str | Path) -> Path:
    return Path(out) / "scene_graph.json"


def mesh_path(out: str | Path) -> Path:
    return Path(out) / "mesh.ply"


def declared(node: str) -> set[str]:
    """The parameters ``node`` declares (from its config dataclasses, as config/osiris.yaml is made)."""
    from osiris_ros.nodes.params_file import node_parameters

    return {p.name for p in node_parameters(node)}


# s a keyframe's parts may take in lock-step before a joining stage gives it up. The nodes' 30 s default
# is for live runs (a part that never comes must not hold a keyframe forever); in lock-step a loaded
# machine's first keyframe (models loading, the simulator's first render) has taken longer than that.
LOCKSTEP_MAX_WAIT_S = 600.0


def overrides(opts: RunOptions) -> dict[str, dict[str, Any]]:
    """Per-node parameters of this run, on top of the params file (node name -> {param: value})."""
    farm = opts.farm_dir or default_farm_dir(opts.bag)
    if opts.uses_ground_truth and not farm:
        raise ValueError(
            f"the ground_truth backends need the simulated farm model (farm_dir); none beside {opts.bag}"
        )
    params: dict[str, dict[str, Any]] = {
        "keyframe_node": {"compressed": bool(opts.compressed), "reliable_sensors": bool(opts.lockstep),
                          "imu.enabled": bool(opts.imu)},
        # the ground_truth backends' true poses come from the player, reliable in lock-step as it plays them
        "depth_node": {"backend": opts.depth, "reliable_truth": bool(opts.lockstep)},
        "segmentation_node": {"backend": opts.semantics, "reliable_truth": bool(opts.lockstep)},
        "mapping_node": {"mesh_save_path": str(mesh_path(opts.out).resolve())},
        "clustering_node": {},
        "scene_graph_node": {"save_path": str(scene_graph_path(opts.out).resolve())},
        "bag_player": {
            "bag": str(Path(opts.bag).resolve()),
            "lockstep": bool(opts.lockstep),
            "rate": float(opts.rate),
            # lock-step needs every frame delivered; real time plays like the ZED driver (best effort)
            "reliable": bool(opts.lockstep),
            # the bag starts (bounded wait) once every node announced itself ready (osiris/ready): loading
            # and DDS discovery take long on a loaded machine, and a replay at a rate that started
            # before the pipeline's own topics matched lost its first keyframes downstream
            "wait_for_subscribers": 180.0 if opts.lockstep else 30.0,
            "wait_for_nodes": [n.name for n in PIPELINE],
        },
    }
    if opts.lockstep:  # nothing may be lost to slowness: a keyframe waits for its parts as long as it takes
        for node, p in params.items():
            if "keyframes.max_wait" in declared(node):
                p["keyframes.max_wait"] = LOCKSTEP_MAX_WAIT_S
        # the graph's places/objects join too: with the node's 10 s, a loaded machine's clustering
        # fell behind, a keyframe's places went in alone and its objects were then refused (older
        # than the graph), so the same bag gave another graph (lines 0.92 / 0.95 against 1.00 / 0.80)
        params["scene_graph_node"]["join_timeout"] = LOCKSTEP_MAX_WAIT_S
    if opts.depth == "ground_truth":
        params["depth_node"]["farm_dir"] = farm
    if opts.semantics == "ground_truth":
        params["segmentation_node"]["farm_dir"] = farm
    for node, extra in opts.extra.items():
        if node not in params:
            raise ValueError(f"parameters for unknown node {node!r}: expected one of {sorted(params)}")
        params[node].update(extra)
    return params


def params_document(opts: RunOptions) -> dict[str, Any]:
    """The overrides as a ROS params-file document (``/**/<node>: ros__parameters: ...``)."""
    return {f"/**/{node}": {"ros__parameters": p} for node, p in overrides(opts).items() if p}


def write_overrides(opts: RunOptions, path: str | Path) -> Path:
    """Write :func:`params_document` to ``path`` (a params file for ``--params-file``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("# made by osiris_ros.pipeline for this run; overrides the main params file\n"
                    + yaml.safe_dump(params_document(opts), sort_keys=True))
    return path


def default_params_file() -> Path:
    """``config/osiris.yaml`` of the installed package (``share/osiris_ros``) or of this checkout."""
    return paths.config_path("osiris.yaml")


def environment() -> dict[str, str]:
    """Environment defaults of a run on one machine: our package importable, our Fast DDS profile
    (shared memory + loopback UDP), discovery on this host only. The caller's values win."""
    root = Path(__file__).resolve().parents[1]
    profile = paths.config_path("fastdds_localhost.xml")
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PYTHONUNBUFFERED": "1"}
    if profile.is_file():
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    if (root / PACKAGE).is_dir():
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH", "")]))
    return env


def ros_args(params_files: list[str | Path]) -> list[str]:
    """``--ros-args --params-file A --params-file B`` (later files override earlier ones)."""
    out = ["--ros-args"]
    for f in params_files:
        out += ["--params-file", str(f)]
    return out
