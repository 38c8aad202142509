"""vla4d datasets in LeRobot's own tools: its trainer, its LIBERO layout and its LIBERO evaluation.

* :mod:`vla4d_data.interop.features`: the policy input features of a vla4d dataset for ``lerobot-train``
  (RGB views and ``observation.state``; depth, which LeRobot 0.6.1 would feed to an RGB backbone, left out);
* :mod:`vla4d_data.interop.libero_layout`: ``vla4d export --layout lerobot-libero``, a dataset in the layout
  LeRobot's LIBERO env produces (``observation.images.image`` / ``image2``, images rotated 180 degrees from
  robosuite's arrays, 8-D state), with the 4D extras kept exact for that orientation.
"""

from vla4d_data.interop.features import policy_input_features

__all__ = ["policy_input_features"]
