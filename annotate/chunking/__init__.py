"""Chunking methods: pure algorithms on numpy arrays, no simulator and no I/O (an import-linter contract in
``pyproject.toml`` keeps it so). A partition of a T-step episode is a sorted int64 array `starts` (starts[0]
== 0, all < T); see `annotate.chunking.labels`.

Methods: `trend` (VLA-4D's consistent-trend merge, the default), `awe` (AWE waypoints) and `keyframe`
(PerAct keyframes), reachable by name through `compute_starts`.
"""

from annotate.chunking.awe import AweConfig, awe_starts, awe_waypoints
from annotate.chunking.inputs import gripper_change_indices
from annotate.chunking.keyframe import KeyframeConfig, keyframe_starts, keyframes
from annotate.chunking.labels import (
    ChunkLabels,
    chunk_actions,
    chunk_lengths,
    labels_from_starts,
    validate_partition,
)
from annotate.chunking.methods import DEFAULT_METHOD, METHODS, ChunkConfig, compute_starts
from annotate.chunking.trend import TrendConfig, trend_starts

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
