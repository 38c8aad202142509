"""Configuration of the render stage (``vla4d render``): one frozen dataclass, checked on construction."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from vla4d_data.schema import CONTROL_FREQ_HZ, PHYSICS_HZ

SUPPORTED_FPS = tuple(f for f in range(1, CONTROL_FREQ_HZ + 1) if CONTROL_FREQ_HZ % f == 0)  # 1 2 4 5 10 20
# Above the control rate, frames are physics substeps: the frame interval must be a whole number of 2 ms
# physics steps (frames are then evenly spaced in time; they fall on control steps only where they coincide).
SUBSTEP_FPS = tuple(f for f in range(CONTROL_FREQ_HZ + 1, PHYSICS_HZ + 1) if PHYSICS_HZ % f == 0)
# 25 50 100 125 250 500
NOOP_THRESHOLD = 1e-4  # OpenVLA's no-op rule: ||a[:6]|| below this and an unchanged gripper command
ReplayMode = Literal["states", "actions"]


@dataclass(frozen=True, kw_only=True)
class RenderOptions:
    """What a rendered frame holds and how frames are sampled: the options that ``vla4d render`` and
    ``vla4d build`` (and their CLIs) share, checked once here.

    Frames are rendered from simulator states at ``fps``. ``fps`` = 20 keeps every control step; a lower rate
    that divides 20 keeps every k-th step (k = 20 / fps) and composes the k actions between kept frames
    (see :func:`vla4d_data.render.actions.compose_actions`). A higher rate (one of ``SUBSTEP_FPS``: 25, 50,
    100, 125, 250, 500 Hz) needs ``replay="actions"``: the recorded actions are re-simulated and the state is
    captured every 500 / fps physics substeps; each frame carries the control action in force at its time
    (see :func:`vla4d_data.render.actions.plan_substep_frames`).
    """

    cameras: tuple[str, ...] = ("agentview", "wrist")  # sim.CAMERA_ALIASES or model camera names
    height: int = 128  # image height in px (128 and 256 are the tested sizes)
    width: int = 128  # image width in px
    fps: int = CONTROL_FREQ_HZ  # output frame rate: divides 20 Hz, or (actions replay) divides 500 Hz
    replay: ReplayMode = "states"  # "states": set the recorded state at every frame (exact);
    # "actions": restore states[0], re-simulate the recorded actions, drop demos that do not end in success
    # actions replay: drop a demo whose state error against its recording exceeds this at any step (None:
    # keep it; demos above LIBERO's 0.01 warning level are flagged in the report either way)
    max_state_error: float | None = None
    drop_noops: bool = True  # OpenVLA's rule: drop step t if ||a_t[:6]|| < 1e-4 and gripper == last kept one
    depth: bool = True  # also write metric depth videos
    # mirror reflections (sim.SimConfig.reflection); False: ~2x faster in stove scenes, depth identical
    reflection: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        name = type(self).__name__
        if not self.cameras:
            raise ValueError(f"{name}.cameras is empty: name at least one camera, e.g. agentview, wrist")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"{name}.cameras has duplicates: {self.cameras}")
        if self.height <= 0 or self.width <= 0:
            raise ValueError(f"image size must be positive, got height={self.height} width={self.width}")
        if self.replay not in ("states", "actions"):
            raise ValueError(f"replay must be 'states' or 'actions', got {self.replay!r}")
        if self.fps > CONTROL_FREQ_HZ:
            if self.fps not in SUBSTEP_FPS:
                raise ValueError(
                    f"fps={self.fps} is above the {CONTROL_FREQ_HZ} Hz control rate but its frame interval is"
                    f" not a whole number of {1000 // PHYSICS_HZ} ms physics steps; use one of {SUBSTEP_FPS}"
                    f" (or one of {SUPPORTED_FPS})"
                )
            if self.replay != "actions":
                raise ValueError(
                    f"fps={self.fps} is above the {CONTROL_FREQ_HZ} Hz control rate: frames between control"
                    " steps exist only when the actions are re-simulated; use replay='actions'"
                    " (--replay actions) (recorded states are only at control steps)"
                )
        elif self.fps not in SUPPORTED_FPS:
            raise ValueError(
                f"fps={self.fps} does not divide the {CONTROL_FREQ_HZ} Hz control rate, so frames would not"
                f" sit on control steps; use one of {SUPPORTED_FPS}"
                f" (or, with replay='actions', {SUBSTEP_FPS})"
            )
        if self.max_state_error is not None and not self.max_state_error > 0:
            raise ValueError(f"max_state_error must be positive or None, got {self.max_state_error}")

    @property
    def stride(self) -> int:
        """Control steps per output frame (20 / fps); 1 above the control rate."""
        return max(1, CONTROL_FREQ_HZ // self.fps)

    @property
    def substeps_per_frame(self) -> int | None:
        """Physics substeps per output frame (500 / fps) above the control rate, else None."""
        return PHYSICS_HZ // self.fps if self.fps > CONTROL_FREQ_HZ else None

    def options(self) -> RenderOptions:
        """The render options alone (of a RenderConfig or a BuildConfig)."""
        return RenderOptions(**{f.name: getattr(self, f.name) for f in dataclasses.fields(RenderOptions)})

    def _ordered_dict(self, order: tuple[str, ...]) -> dict[str, Any]:
        # Provenance records keep their historical key order, so that datasets keep their bytes.
        out = dataclasses.asdict(self)
        assert set(out) == set(order), sorted(set(out) ^ set(order))
        return {k: out[k] for k in order}


@dataclass(frozen=True, kw_only=True)
class RenderConfig(RenderOptions):
    """One render run (``vla4d render``): LIBERO demo HDF5 files in, one LeRobot v3.0 dataset out, with the
    :class:`RenderOptions`."""

    inputs: tuple[Path, ...]  # LIBERO HDF5 files, or folders searched (recursively) for *.hdf5
    output: Path  # dataset root to create; must not hold another dataset (see `overwrite`)
    repo_id: str = "vla4d/libero_rendered"  # LeRobot repo id recorded in the dataset (never pushed here)
    max_demos: int | None = None  # render at most this many demos in total (for quick looks); None = all
    overwrite: bool = False  # replace an existing *vla4d-written or empty* output folder
    parallel_encoding: bool = False  # LeRobot's one-process-per-video encoding (off: 2-core shared machines)
    progress: bool = True  # tqdm progress bar
    demo_keys: tuple[str, ...] | None = None  # only these demo groups (e.g. "demo_0"); None = all

    _ORDER = ("inputs", "output", "repo_id", "cameras", "height", "width", "fps", "replay", "max_state_error",
              "drop_noops", "depth", "reflection", "max_demos", "overwrite", "parallel_encoding", "progress",
              "demo_keys")

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple(Path(p) for p in self.inputs))
        object.__setattr__(self, "output", Path(self.output))
        if not self.inputs:
            raise ValueError(
                "RenderConfig.inputs is empty: pass LIBERO *_demo.hdf5 files or folders holding them"
            )
        super().__post_init__()
        if not self.repo_id or "/" not in self.repo_id:
            raise ValueError(f"repo_id must look like 'owner/name', got {self.repo_id!r}")
        if self.max_demos is not None and self.max_demos <= 0:
            raise ValueError(f"max_demos must be positive or None, got {self.max_demos}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready copy (paths as strings), for provenance records."""
        out = self._ordered_dict(self._ORDER)
        out["inputs"] = [str(p) for p in self.inputs]
        out["output"] = str(self.output)
        out["cameras"] = list(self.cameras)
        out["demo_keys"] = None if self.demo_keys is None else list(self.demo_keys)
        return out
