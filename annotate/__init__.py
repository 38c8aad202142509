"""Chunking of robot demonstrations into variable-duration action chunks (VLA-4D's dt labels).

* :mod:`annotate.chunking`: the methods, pure numpy (re-exported here);
* :mod:`annotate.dataset`, :mod:`annotate.run`, :mod:`annotate.review`, :mod:`annotate.stats`: reading and
  writing chunked LeRobot datasets, the review tools and statistics (the ``annotate`` CLI,
  :mod:`annotate.cli`);
* :mod:`annotate.executability`: a check in the simulator that held chunk commands retrace the demos.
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
