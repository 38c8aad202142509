"""Keys and files that `annotate` adds to a LeRobot dataset (the dataset's own keys are in vla4d_data.constants).

Per-frame features (one value per frame, added to the data parquet files by `annotate.dataset.write_annotated`; the
values are `annotate.labels.ChunkLabels`):

* ``chunk.index`` int64: index of the frame's chunk within its episode (0, 1, ...).
* ``chunk.start`` bool: True on the first frame of each chunk; the chunk-level sample of VLA-4D is the
  observation at such a frame.
* ``chunk.dt`` float32 seconds: duration of the frame's chunk, length / fps (VLA-4D's temporal label).
* ``chunk.time_left`` float32 seconds: (chunk end - frame) / fps, so it equals ``chunk.dt`` on a chunk's
  first frame and 1 / fps on its last.

Sidecar files under ``meta/vla4d/`` (LeRobot ignores unknown files under meta/):

* ``chunks.parquet``: one row per chunk, the chunk-level samples (see `CHUNK_COLUMNS`).
* ``annotation.json``: how the labels were made (see `ANN_*` keys).
"""

from __future__ import annotations

from vla4d_data.constants import VLA4D_META_DIR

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
# `episode_index` and the 8-D action [dx(3), dtheta(3), grip, dt] (`annotate.labels.chunk_actions`).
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
