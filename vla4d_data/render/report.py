"""The run report of the render stage: what went in, what came out, and every dropped demo with its reason."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

# Kinds of dropped demos. Cleaning drops are expected and leave the run successful; the others are errors:
# the run still renders every other demo, writes its report, and then fails (non-zero exit in the CLI).
CLEANING_KINDS = frozenset({"invalid_actions", "replay_failed", "replay_diverged", "all_noops"})
ERROR_KINDS = frozenset({"unreadable_file", "corrupt_demo", "unknown_task", "sim_error"})


@dataclass
class RunReport:
    """Counts of one run; written as JSON to ``meta/vla4d/report.json`` of the dataset."""

    files: list[str] = field(default_factory=list)
    episodes_in: int = 0  # demo groups found in the input files
    episodes_out: int = 0
    frames_out: int = 0
    source_steps_in: int = 0  # steps of the demos that were read successfully
    noops_removed: int = 0  # in the episodes written
    actions_clipped: int = 0  # composed action components clipped to [-1, 1] (fps < 20)
    invalid_actions_rejected: int = 0  # demos with NaN / inf / out-of-range actions
    replays_flagged: int = 0  # actions replay: episodes kept whose state error exceeded LIBERO's 0.01 warning
    dropped: list[dict[str, Any]] = field(default_factory=list)  # {file, demo, kind, reason, ...}
    episodes: list[dict[str, Any]] = field(default_factory=list)  # {index, file, demo, frames, noops, ...}
    render_s: float = 0.0  # simulator time: restores, replays and renders
    write_s: float = 0.0  # LeRobot add_frame / save_episode (image staging, video encoding, parquet)
    wall_s: float = 0.0

    @property
    def errors(self) -> list[dict[str, Any]]:
        return [d for d in self.dropped if d["kind"] in ERROR_KINDS]

    def drop(self, file: Path, demo: str | None, kind: str, reason: str, **details: Any) -> None:
        assert kind in CLEANING_KINDS | ERROR_KINDS, kind
        if kind == "invalid_actions":
            self.invalid_actions_rejected += 1
        self.dropped.append({"file": str(file), "demo": demo, "kind": kind, "reason": reason, **details})
        logger.warning("dropped %s %s (%s): %s", file, demo or "", kind, reason)

    def to_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items()}
        out["errors"] = len(self.errors)
        out["frames_per_s"] = self.frames_out / self.wall_s if self.wall_s else None
        out["render_s_per_frame"] = self.render_s / self.frames_out if self.frames_out else None
        out["write_s_per_frame"] = self.write_s / self.frames_out if self.frames_out else None
        return out

    def summary(self) -> str:
        kinds: dict[str, int] = {}
        for d in self.dropped:
            kinds[d["kind"]] = kinds.get(d["kind"], 0) + 1
        fps = f"{self.frames_out / self.wall_s:.2f}" if self.wall_s else "-"
        return (
            f"{self.episodes_out}/{self.episodes_in} episodes, {self.frames_out} frames, "
            f"{self.noops_removed} no-ops removed, dropped {len(self.dropped)} {kinds or ''}, "
            f"{self.wall_s:.1f} s ({fps} frames/s)"
        )
