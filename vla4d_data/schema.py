"""Every key, file name, rate and dimension that vla4d's packages share, in one place (like lerobot's
``utils/constants.py``): the rendered dataset's keys, the chunk labels ``annotate`` adds, and LIBERO's rates.

Conventions of the stored values (see :mod:`vla4d_data.sim` for how they are produced):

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

# -- rates and sizes of LIBERO (robosuite 1.4.0 under LIBERO) ----------------------------------------------
CONTROL_FREQ_HZ = 20  # LIBERO's control rate: one action per 50 ms
PHYSICS_HZ = 500  # robosuite's physics rate (macros.SIMULATION_TIMESTEP = 2 ms; a test checks it against sim)
SUBSTEPS_PER_CONTROL = PHYSICS_HZ // CONTROL_FREQ_HZ  # 25 physics steps per control step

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
# (7,) float32 OSC_POSE command as recorded (dx dy dz droll dpitch dyaw, gripper -1 open/+1 close)
ACTION = "action"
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
# noise-injected source demos only (``vla4d demos generate --action-noise``): "expert_actions", the source's
# dataset the action column was taken from (the expert's own commands; the executed, noised actions are the
# source's ``actions``). Absent: the action column is the executed ``actions`` (LIBERO's files)
EP_ACTION_SOURCE = "action_source"
EP_INIT_STATE = "init_state"  # states[0] of the source demo: the flattened MuJoCo state to restore
EP_MODEL_FILE = "model_xml_file"  # sidecar file holding the source demo's model_xml (relative to the root)
EP_SOURCE_STEPS = "source_steps"  # index into the source demo of every stored frame (its control step)
EP_SOURCE_SUBSTEPS = "source_substeps"  # fps > 20 only: physics substeps (2 ms) into that control step
EP_VERSIONS = "versions"  # sim.versions() of the rendering process
EP_RENDER_CONFIG = "render_config"  # RenderConfig as a dict


# ==================================================================================================
# Chunk labels that `annotate` adds to a dataset
# ==================================================================================================
# Keys and files that `annotate` adds to a LeRobot dataset (the dataset's own keys are above).
#
# Per-frame features (one value per frame, added to the data parquet files by
# `annotate.dataset.write_annotated`; the
# values are `annotate.chunking.labels.ChunkLabels`):
#
# * ``chunk.index`` int64: index of the frame's chunk within its episode (0, 1, ...).
# * ``chunk.start`` bool: True on the first frame of each chunk; the chunk-level sample of VLA-4D is the
#   observation at such a frame.
# * ``chunk.dt`` float32 seconds: duration of the frame's chunk, length / fps (VLA-4D's temporal label).
# * ``chunk.time_left`` float32 seconds: (chunk end - frame) / fps, so it equals ``chunk.dt`` on a chunk's
#   first frame and 1 / fps on its last.
#
# Sidecar files under ``meta/vla4d/`` (LeRobot ignores unknown files under meta/):
#
# * ``chunks.parquet``: one row per chunk, the chunk-level samples (see `CHUNK_COLUMNS`).
# * ``annotation.json``: how the labels were made (see `ANN_*` keys).


# -- per-frame label features --------------------------------------------------------------------------
CHUNK_INDEX = "chunk.index"
CHUNK_START = "chunk.start"
CHUNK_DT = "chunk.dt"
CHUNK_TIME_LEFT = "chunk.time_left"
CHUNK_KEYS = (CHUNK_INDEX, CHUNK_START, CHUNK_DT, CHUNK_TIME_LEFT)

# LeRobot feature specs of the labels (shape (1,) is stored as a scalar column by LeRobot).
CHUNK_FEATURES: dict[str, dict] = {
    CHUNK_INDEX: {"dtype": "int64", "shape": (1,), "names": None},
    CHUNK_START: {"dtype": "bool", "shape": (1,), "names": None},
    CHUNK_DT: {"dtype": "float32", "shape": (1,), "names": None},
    CHUNK_TIME_LEFT: {"dtype": "float32", "shape": (1,), "names": None},
}

# -- sidecars ------------------------------------------------------------------------------------------
CHUNKS_FILE = f"{VLA4D_META_DIR}/chunks.parquet"
ANNOTATION_FILE = f"{VLA4D_META_DIR}/annotation.json"

# Columns of chunks.parquet: the chunk-level sample is the observation at frame `start` of episode
# `episode_index` and the 8-D action [dx(3), dtheta(3), grip, dt] (`annotate.chunking.labels.chunk_actions`).
CHUNK_ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper", "dt")
CHUNK_COLUMNS = ("episode_index", "chunk_index", "start", "length", "dt", "action")

# Keys of annotation.json.
ANN_METHOD = "method"  # "trend" / "awe" / "keyframe"
ANN_PARAMS = "params"  # the method's frozen config as a dict
ANN_INPUTS = "inputs"  # which dataset arrays the method read, and how derived ones were computed
ANN_FPS = "fps"  # sampling frequency the dts were computed at
ANN_NUM_EPISODES = "num_episodes"
ANN_NUM_FRAMES = "num_frames"
ANN_NUM_SAMPLES = "num_samples"  # number of chunks = chunk-level samples
ANN_INPUT = "input_dataset"  # {"path": ..., "data_hash": ...} of the dataset that was annotated
ANN_EDITED = "edited_by_hand"  # False from `annotate chunk`, True from `annotate apply`
ANN_EDITED_EPISODES = "edited_episodes"  # episodes whose partition a person changed (apply)
ANN_EDIT_FILES = "edit_files"  # the edit files that were applied
ANN_PREVIOUS = "previous_annotation"  # annotation.json of the input, when it was already annotated
ANN_VERSION = "annotate_version"
ANNOTATION_VERSION = 1
