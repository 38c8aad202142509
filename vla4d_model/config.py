"""The compact VLA-4D's configuration: sizes, inputs and the paper's ablation switches, in one frozen
dataclass.

Every switch the paper ablates is a field (``docs/methods.md``): the spatial and temporal embeddings
(``spatial``, ``temporal``), the fusion (``fusion``: ``attention`` as in the paper, ``concat``, ``weight``, or
``none``: no 4D cues), actions with or without the duration ``dt`` (``use_dt``), and the inputs (``history``
> 1: video instead of a single image; ``proprio``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

Fusion = Literal["attention", "concat", "weight", "none"]
DtLabel = Literal["time_left", "dt"]
PointPool = Literal["workspace_mean", "clip_mean"]
TimeOrigin = Literal["episode", "now"]
# Values of fields added after the first model, for a policy.json written before them (its behaviour).
LEGACY = {
    "point_pool": "clip_mean",
    "fusion_identity": False,
    "proprio_norm": False,
    "time_origin": "episode",
}
# The executed action: each predicted command is an OSC_POSE delta per control step of the dataset's fps,
# held for the predicted dt (rounded to control steps; with an action horizon > 1, the predicted commands
# are executed in order for dt); recorded in policy.json, checked by evaluation.
ACTION_CONVENTION = "osc_pose_delta_per_step_held_for_dt"
FUSIONS: tuple[str, ...] = ("attention", "concat", "weight", "none")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and inputs of :class:`vla4d_model.model.VLA4D`."""

    cameras: tuple[str, ...] = ("agentview", "wrist")  # views, by the dataset's camera aliases
    image_size: int = 64  # images are resized to image_size x image_size for the visual encoder
    patch: int = 16  # patch side in resized pixels: (image_size / patch)^2 visual tokens per view and frame
    width: int = 128  # token width
    layers: int = 4  # transformer layers
    heads: int = 4  # attention heads of the transformer
    fourier_dim: int = 64  # d: psi(x) has d features (d/2 frequencies, cos and sin)
    spatial_sigma: float = 6.0  # std of the initial spatial frequencies, rad per metre
    temporal_sigma: float = 1.0  # std of the initial temporal frequencies, rad per second
    history: int = 1  # frames per sample: 1 = the current image, > 1 = a short video ending at it
    history_stride: int = 5  # frames between two history frames (at 20 fps: 0.25 s)
    spatial: bool = True  # psi(p3D): the 3D point of each visual token (from depth and the camera)
    temporal: bool = True  # psi(t): the time of each visual token's frame
    fusion: Fusion = "attention"  # how 4D cues enter the visual tokens
    # A proprioception token (eef pose, gripper). Off by default: with it (standardised) the suite models
    # fitted their data from the robot's pose alone and ignored the images (vla4d-model reliance: images
    # 0.002, proprioception 0.87); they failed every benchmark episode they ran, where the same training
    # without it solved 15 of 20 held-out layouts (benchmarks/results/policy/reliance_libero_spatial_20k/).
    proprio: bool = False
    use_dt: bool = True  # predict the action's duration dt (else every action lasts one control step)
    dt_label: DtLabel = "time_left"  # the dt target of a frame: the time left in its chunk, or the chunk's dt
    max_words: int = 24  # instruction tokens (words) kept
    dropout: float = 0.0
    point_pool: PointPool = "workspace_mean"  # a patch's 3D point: mean of its in-workspace pixels
    # 3D points per visual token and side: 1, one point per patch; S > 1, the patch's S x S sub-patches each
    # give a point (pooled the same way) and the token's spatial embedding psi reads all S^2 of them, so a
    # token's geometry is finer than its appearance at no extra tokens.
    point_sub: int = 1
    fusion_identity: bool = True  # fusion keys/values carry each token's view and patch embedding, so a token
    # can find its own point by position, not only by appearance
    proprio_norm: bool = True  # proprioception standardised with the training frames' mean and std
    # Commands predicted per policy call. 1: the frame's chunk command (the chunk's mean delta), held for dt
    # (the paper's action). H > 1: the next H per-step commands (an action chunk, as ACT / OpenVLA-OFT),
    # executed in order for dt (at most H steps), then the policy observes again.
    action_horizon: int = 1
    # What a frame's time psi(t) is measured from: "episode", its start (with history 1, the absolute clock,
    # which keeps running after a failed grasp: a shortcut the 6,000-step models leaned on hardest); "now",
    # the current frame (history frames at -0.25 s, -0.5 s, ...; with history 1 the time carries nothing).
    time_origin: TimeOrigin = "episode"

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        if not self.cameras:
            raise ValueError("ModelConfig needs at least one camera")
        if self.image_size % self.patch:
            raise ValueError(f"image_size {self.image_size} is not a multiple of patch {self.patch}")
        if self.patch % 4:
            raise ValueError(f"patch must be a multiple of 4 (the stem downsamples 4x), got {self.patch}")
        if self.fourier_dim % 2 or self.fourier_dim < 2:
            raise ValueError(f"fourier_dim must be even and >= 2, got {self.fourier_dim}")
        if self.width % self.heads:
            raise ValueError(f"width {self.width} is not a multiple of heads {self.heads}")
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {', '.join(FUSIONS)}, got {self.fusion!r}")
        if self.fusion != "none" and not (self.spatial or self.temporal):
            raise ValueError("fusion of 4D cues needs spatial or temporal on (or fusion='none')")
        if self.dt_label not in ("time_left", "dt"):
            raise ValueError(f"dt_label must be 'time_left' or 'dt', got {self.dt_label!r}")
        if self.point_pool not in ("workspace_mean", "clip_mean"):
            raise ValueError(f"point_pool must be 'workspace_mean' or 'clip_mean', got {self.point_pool!r}")
        if self.time_origin not in ("episode", "now"):
            raise ValueError(f"time_origin must be 'episode' or 'now', got {self.time_origin!r}")
        if self.point_sub < 1 or (self.image_size // self.patch * self.point_sub) > self.image_size:
            raise ValueError(f"point_sub must be >= 1 and at most the patch side, got {self.point_sub}")
        if self.action_horizon < 1:
            raise ValueError(f"action_horizon must be >= 1, got {self.action_horizon}")
        if self.history < 1 or self.history_stride < 1:
            raise ValueError(
                f"history and history_stride must be >= 1, got {self.history}, {self.history_stride}"
            )

    @property
    def grid(self) -> int:
        """Patches per image side."""
        return self.image_size // self.patch

    @property
    def point_grid(self) -> int:
        """3D points per image side: ``grid * point_sub``."""
        return self.grid * self.point_sub

    @property
    def out_dim(self) -> int:
        """Network outputs: per predicted step [dx(3), dtheta(3), grip], then dt."""
        return 7 * self.action_horizon + 1

    @property
    def uses_4d(self) -> bool:
        return self.fusion != "none"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"] = list(self.cameras)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown ModelConfig fields {unknown}")
        d = {**{k: v for k, v in LEGACY.items() if k not in d}, **d}  # a checkpoint from before those fields
        return cls(**{k: tuple(v) if k == "cameras" else v for k, v in d.items()})


def differing_keys(*records: dict[str, Any]) -> list[str]:
    """The keys (sorted) whose values are not the same in all the records (a key one lacks counts as None)."""
    keys = set().union(*records)
    return sorted(k for k in keys if any(r.get(k) != records[0].get(k) for r in records[1:]))
