"""The input features a LeRobot policy should see in a vla4d dataset.

LeRobot 0.6.1 derives a policy's inputs from the dataset when ``--policy.input_features`` is not given
(``lerobot.utils.feature_utils.dataset_to_policy_features``): every ``video`` feature becomes a VISUAL input,
whatever its name or ``info`` (``is_depth_map`` only changes how it is decoded), so ACT's and diffusion's RGB
backbones are handed the 1-channel depth maps and fail (ACT: "expected input[4, 1, 128, 128] to have 3
channels"; diffusion: "observation.depth.agentview does not match observation.images.agentview"). There is no
depth feature type to declare instead. The other ``observation.*`` arrays (camera matrices, joints, sim time)
become STATE features that ACT and diffusion never read (they read ``observation.state`` only).

So the route is LeRobot's own override: ``--policy.input_features`` with the RGB views and the state, which
:func:`policy_input_features` computes from a dataset's ``meta/info.json`` (``vla4d lerobot-features DIR``
prints it as the JSON that flag takes). Depth is still decoded into every batch; it just never reaches the
policy. Measured alternatives: renaming depth keys does not help (dtype decides), and dropping depth
(``lerobot-edit-dataset --operation.type remove_feature``) loses the 4D data.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from vla4d_data import schema as C


def policy_input_features(root: str | Path) -> dict[str, dict[str, Any]]:
    """``{key: {"type": ..., "shape": [...]}}`` for ``--policy.input_features``: every RGB video (channels
    first, as LeRobot's policies take it) and ``observation.state``.

    Raises:
        FileNotFoundError: ``root`` holds no ``meta/info.json``.
        ValueError: the dataset has no RGB video or no ``observation.state``.
    """
    info_path = Path(root) / "meta" / "info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"{info_path}: not found (is {root} a LeRobot dataset?)")
    feats = json.loads(info_path.read_text())["features"]
    out: dict[str, dict[str, Any]] = {}
    if C.OBS_STATE not in feats:
        raise ValueError(f"{info_path}: no {C.OBS_STATE} feature")
    out[C.OBS_STATE] = {"type": "STATE", "shape": list(feats[C.OBS_STATE]["shape"])}
    for key, ft in feats.items():
        if ft.get("dtype") not in ("video", "image") or (ft.get("info") or {}).get("is_depth_map"):
            continue  # LeRobot's own depth flag (vla4d's depth keys carry it)
        h, w, c = ft["shape"]
        out[key] = {"type": "VISUAL", "shape": [c, h, w]}
    if len(out) == 1:
        raise ValueError(f"{info_path}: no RGB video feature for a policy to see")
    return out
