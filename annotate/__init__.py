"""Chunking of robot demonstrations into variable-duration action chunks (VLA-4D's dt labels).

Pure algorithms on numpy arrays, no simulator and no I/O. A partition of a T-step episode is a sorted
int64 array `starts` (starts[0] == 0, all < T); see `annotate.labels`.

Methods: `trend` (VLA-4D's consistent-trend merge, the default), `awe` (AWE waypoints) and `keyframe`
(PerAct keyframes), reachable by name through `compute_starts`.
"""

from annotate.awe import AweConfig, awe_starts, awe_waypoints
from annotate.inputs import gripper_change_indices
from annotate.keyframe import KeyframeConfig, keyframe_starts, keyframes
from annotate.labels import ChunkLabels, chunk_actions, chunk_lengths, labels_from_starts, validate_partition
from annotate.methods import DEFAULT_METHOD, METHODS, ChunkConfig, compute_starts
from annotate.trend import TrendConfig, trend_starts

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "AweConfig",
    "ChunkConfig",
    "ChunkLabels",
    "KeyframeConfig",
    "TrendConfig",
    "awe_starts",
    "awe_waypoints",
    "chunk_actions",
    "chunk_lengths",
    "compute_starts",
    "gripper_change_indices",
    "keyframe_starts",
    "keyframes",
    "labels_from_starts",
    "trend_starts",
    "validate_partition",
]
