"""The video checks of ``vla4d validate``: every episode's frame count from the demuxed packets, and (by
default) every frame of every video decoded once, front to back, so that a damaged stretch anywhere is
found."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vla4d_data.inspect.consistency import _Report


def _video_frame_counts(path: Path, ranges: list[tuple[int, float, float]], fps: float) -> dict[int, int]:
    """Frames per episode in one video file, from demuxed packet timestamps (no decoding)."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        times = np.array(
            sorted(float(p.pts * p.time_base) for p in container.demux(stream) if p.pts is not None)
        )
    half = 0.5 / fps
    return {ep: int(((times >= a - half) & (times < b - half)).sum()) for ep, a, b in ranges}


def _decode_all(path: Path, ranges: list[tuple[int, float, float]], fps: float) -> tuple[dict[int, int], str]:
    """Frames per episode that decode, when the whole file is decoded front to back (every frame, each
    once: cheaper than the sampled random-access reads), and the decoder's error ("" when none)."""
    import av

    times, error = [], ""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        try:
            for frame in container.decode(stream):
                if frame.pts is not None:
                    times.append(float(frame.pts * frame.time_base))
        except Exception as err:  # noqa: BLE001 - a frame that does not decode is the finding
            last = f" after {times[-1]:.2f} s" if times else " at the start"
            error = f"decoding stops{last}: {type(err).__name__}: {err}"
    t, half = np.array(times), 0.5 / fps
    return {ep: int(((t >= a - half) & (t < b - half)).sum()) for ep, a, b in ranges}, error


def check_videos(root: Path, meta, rep: _Report, decode_all: bool = True) -> None:
    eps = meta.episodes.to_pandas() if hasattr(meta.episodes, "to_pandas") else meta.episodes
    for key in meta.video_keys:
        groups: dict[Path, list] = {}
        for _, row in eps.iterrows():
            ep = int(row["episode_index"])
            path = root / meta.video_path.format(
                video_key=key,
                chunk_index=int(row[f"videos/{key}/chunk_index"]),
                file_index=int(row[f"videos/{key}/file_index"]),
            )
            groups.setdefault(path, []).append(
                (
                    ep,
                    float(row[f"videos/{key}/from_timestamp"]),
                    float(row[f"videos/{key}/to_timestamp"]),
                    int(row["length"]),
                )
            )
        for path, rows in groups.items():
            rel = str(path.relative_to(root))
            if not path.exists():
                for ep, *_ in rows:
                    rep.add(rel, ep, key, "video file is missing", "missing video")
                continue
            try:
                counts = _video_frame_counts(path, [(e, a, b) for e, a, b, _ in rows], meta.fps)
            except Exception as err:  # noqa: BLE001 - any demux failure is the finding
                rep.add(rel, None, key, f"video cannot be read: {err}")
                continue
            for ep, _, _, length in rows:
                if counts[ep] != length:
                    rep.add(rel, ep, key, f"video has {counts[ep]} frames for the episode, expected {length}")
            if not decode_all:
                continue
            decoded, error = _decode_all(path, [(e, a, b) for e, a, b, _ in rows], meta.fps)
            if error:
                rep.add(rel, None, key, error, "decode all")
            for ep, _, _, length in rows:
                if counts[ep] == length and decoded[ep] != length:
                    rep.add(rel, ep, key, f"only {decoded[ep]} of the episode's {length} frames decode",
                            "decode all")
