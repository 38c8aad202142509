"""Every key and file name of the datasets vla4d writes, in one place (like lerobot's ``utils/constants.py``).

Conventions of the stored values (see ``vla4d_data/sim.py`` for how they are produced):

* Images are **upright** (row 0 = top of the picture): robosuite's raw arrays with rows reversed, never
  rotated 180 degrees (OpenVLA/openpi/LeRobot's LIBERO ports do that, which mirrors the picture and breaks
  the camera matrices). ``IMAGE_CONVENTION`` is recorded in every dataset's provenance.
* Depth is metric, the distance along the optical axis (z), aligned pixel for pixel with the RGB frame of
  the same camera. It is written as float32 metres and stored by LeRobot as 12-bit log-quantised lossless
  HEVC; LeRobot reads it back as float32 (1, H, W) **millimetres** by default (``depth_output_unit``).
* With LIBERO's 4x MSAA a depth pixel (u, v) was sampled at ``(u, v) + sim.DEPTH_SAMPLE_OFFSET``, not at the
  pixel centre: back-project with ``sim.backproject`` (it uses the offset) to get millimetre-exact points.
* Camera matrices are per frame (the wrist camera moves every step): ``K`` for the upright image, and the
  camera-to-world pose in OpenCV axes (x right, y down, z forward), both flattened row-major.
"""

from __future__ import annotations

# -- per-frame features ------------------------------------------------------------------------------
OBS = "observation"
OBS_IMAGES = f"{OBS}.images"  # + ".<camera>": RGB video (H, W, 3) uint8, upright
OBS_DEPTH = f"{OBS}.depth"  # + ".<camera>": depth video (H, W, 1), float32 metres in, LeRobot depth map
OBS_CAMERA = f"{OBS}.camera"  # + ".<camera>.intrinsics" / ".<camera>.extrinsics"
# (9,) float32: eef pos (3, m, world frame) + eef quat (4, x y z w) + gripper finger qpos (2, m)
OBS_STATE = f"{OBS}.state"
OBS_JOINT_POS = f"{OBS}.joint_pos"  # (7,) float32 arm joint angles, radians
# (1,) float64 in the parquet (LeRobot's reader returns float32): MuJoCo data.time of the frame's state, s
OBS_SIM_TIME = f"{OBS}.sim_time"
ACTION = "action"  # (7,) float32 OSC_POSE command as recorded (dx dy dz droll dpitch dyaw, gripper -1 open/+1 close)
TIMESTAMP = "timestamp"  # LeRobot's own: frame_index / fps, seconds (written by LeRobot, not by us)
TASK = "task"  # LeRobot's task string = the demo's language instruction

STATE_NAMES = ("eef_x", "eef_y", "eef_z", "eef_qx", "eef_qy", "eef_qz", "eef_qw", "gripper_q0", "gripper_q1")
JOINT_NAMES = tuple(f"joint_{i}" for i in range(7))
ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
STATE_DIM = len(STATE_NAMES)
ACTION_DIM = len(ACTION_NAMES)
INTRINSICS_DIM = 9  # K (3, 3) flattened row-major, pixels
EXTRINSICS_DIM = 16  # T_world_cam (4, 4) flattened row-major, metres, OpenCV axes

IMAGE_CONVENTION = "upright"  # rows reversed from robosuite's OpenGL order, not rotated (see module doc)
ROBOT_TYPE = "panda"  # LIBERO's Franka Panda with OSC_POSE control


def image_key(camera: str) -> str:
    """RGB video key of a camera alias, e.g. ``observation.images.agentview``."""
    return f"{OBS_IMAGES}.{camera}"


def depth_key(camera: str) -> str:
    """Depth video key of a camera alias, e.g. ``observation.depth.wrist``."""
    return f"{OBS_DEPTH}.{camera}"


def intrinsics_key(camera: str) -> str:
    """Flattened 3x3 intrinsics key, e.g. ``observation.camera.agentview.intrinsics``."""
    return f"{OBS_CAMERA}.{camera}.intrinsics"


def extrinsics_key(camera: str) -> str:
    """Flattened 4x4 camera-to-world (OpenCV axes) key, e.g. ``observation.camera.agentview.extrinsics``."""
    return f"{OBS_CAMERA}.{camera}.extrinsics"


def camera_names(keys, prefix: str = OBS_IMAGES) -> list[str]:
    """The camera aliases among feature keys (in their order) that have ``prefix`` (``OBS_IMAGES``: RGB video,
    ``OBS_DEPTH``: depth video), e.g. ``["agentview", "wrist"]``."""
    return [k.removeprefix(prefix + ".") for k in keys if k.startswith(prefix + ".")]


# -- per-episode metadata: sidecar files under the dataset's meta/ folder ----------------------------------
# LeRobot's episodes parquet has a fixed schema, and LeRobot ignores files it does not know under meta/,
# so vla4d's provenance lives beside it. (lerobot-edit-dataset merge/split does not carry these files.)
VLA4D_META_DIR = "meta/vla4d"
RUN_FILE = f"{VLA4D_META_DIR}/run.json"  # render config, versions, inputs of the run that wrote the dataset
REPORT_FILE = f"{VLA4D_META_DIR}/report.json"  # cleaning report: episodes in/out, no-ops, drops and reasons
EPISODE_META_DIR = f"{VLA4D_META_DIR}/episodes"
EPISODE_META_FILE = EPISODE_META_DIR + "/episode_{index:06d}.json"  # provenance + states[0] of one episode
EPISODE_MODEL_FILE = EPISODE_META_DIR + "/episode_{index:06d}.xml.gz"  # the source demo's model_xml, gzip

# Keys inside an episode's sidecar JSON.
EP_SOURCE_FILE = "source_file"  # path of the LIBERO HDF5 file
EP_SOURCE_DEMO = "source_demo"  # demo group, e.g. "demo_3" (or a generator seed for generated data)
EP_SOURCE_HASH = "source_content_hash"  # libero_hdf5.demo_content_hash of the source demo
EP_INIT_STATE = "init_state"  # states[0] of the source demo: the flattened MuJoCo state to restore
EP_MODEL_FILE = "model_xml_file"  # sidecar file holding the source demo's model_xml (relative to the root)
EP_SOURCE_STEPS = "source_steps"  # index into the source demo of every stored frame (its control step)
EP_SOURCE_SUBSTEPS = "source_substeps"  # fps > 20 only: physics substeps (2 ms) into that control step
EP_VERSIONS = "versions"  # sim.versions() of the rendering process
EP_RENDER_CONFIG = "render_config"  # RenderConfig as a dict
