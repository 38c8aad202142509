"""Chunking algorithms of `annotate`: literal cases with hand-computed answers, properties, errors."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from annotate import (
    AweConfig,
    KeyframeConfig,
    TrendConfig,
    awe_starts,
    awe_waypoints,
    chunk_actions,
    compute_starts,
    gripper_change_indices,
    keyframe_starts,
    keyframes,
    labels_from_starts,
    trend_starts,
    validate_partition,
)

OPEN, CLOSE = -1.0, 1.0


def steps(*segments: tuple[int, list[float], float]) -> np.ndarray:
    """Builds (T, 7) actions from (n_steps, 6-vector motion, gripper) segments."""
    rows = [np.r_[np.asarray(m, float), g] for n, m, g in segments for _ in range(n)]
    return np.array(rows)


X = [0.5, 0, 0, 0, 0, 0]
Y = [0, 0.5, 0, 0, 0, 0]
STILL = [0, 0, 0, 0, 0, 0]


# ----------------------------------------------------------------------------------------- partitions


def test_validate_partition_accepts_and_returns_int64():
    out = validate_partition([0, 2, 5], 6)
    assert out.dtype == np.int64 and out.tolist() == [0, 2, 5]


@pytest.mark.parametrize(
    ("starts", "T", "match"),
    [
        ([], 5, "empty"),
        ([1, 3], 5, r"starts\[0\] must be 0"),
        ([0, 3, 3], 5, "strictly increasing"),
        ([0, 4, 2], 5, "strictly increasing"),
        ([0, 5], 5, "must be < T"),
        ([[0, 1]], 5, "1-D"),
        ([0.0, 2.0], 5, "integers"),
        ([0], 0, "positive integer"),
    ],
)
def test_validate_partition_names_the_problem(starts, T, match):
    with pytest.raises(ValueError, match=match):
        validate_partition(np.asarray(starts), T)


def test_labels_from_starts_hand_computed():
    lab = labels_from_starts([0, 2, 5], 6, fps=10.0)
    assert lab.chunk_index.dtype == np.int64 and lab.chunk_index.tolist() == [0, 0, 1, 1, 1, 2]
    assert lab.chunk_start.tolist() == [True, False, True, False, False, True]
    assert lab.chunk_dt.dtype == np.float32
    np.testing.assert_allclose(lab.chunk_dt, [0.2, 0.2, 0.3, 0.3, 0.3, 0.1], rtol=1e-6)
    np.testing.assert_allclose(lab.chunk_time_left, [0.2, 0.1, 0.3, 0.2, 0.1, 0.1], rtol=1e-6)
    assert lab.chunk_time_left.dtype == np.float32


def test_chunk_actions_hand_computed():
    a = steps((2, [0.2, 0, 0, 0, 0, 0.1], OPEN), (1, [0.4, 0, 0, 0, 0, 0.3], OPEN), (2, Y, CLOSE))
    out = chunk_actions(a, [0, 3], fps=20.0)
    assert out.shape == (2, 8)
    np.testing.assert_allclose(out[0], [0.8 / 3, 0, 0, 0, 0, 0.5 / 3, OPEN, 3 / 20])
    np.testing.assert_allclose(out[1], [0, 0.5, 0, 0, 0, 0, CLOSE, 2 / 20])


def test_chunk_actions_rejects_chunk_spanning_gripper_change():
    a = steps((2, X, OPEN), (2, X, CLOSE))
    with pytest.raises(ValueError, match="changes its gripper command at step 2"):
        chunk_actions(a, [0], fps=20.0)


# ----------------------------------------------------------------------------------------------- trend


def test_trend_direction_change_splits():
    assert trend_starts(steps((3, X, OPEN), (3, Y, OPEN))).tolist() == [0, 3]


def test_trend_small_turn_merges_large_turn_splits():
    tilt = [0.5 * math.cos(math.radians(10)), 0.5 * math.sin(math.radians(10)), 0, 0, 0, 0]
    assert trend_starts(steps((3, X, OPEN), (3, tilt, OPEN))).tolist() == [0]
    cfg = TrendConfig(angle_deg=5.0)
    assert trend_starts(steps((3, X, OPEN), (3, tilt, OPEN)), config=cfg).tolist() == [0, 3]


def test_trend_still_steps_merge_and_separate_from_motion():
    # Tiny jitter below the thresholds is still; still runs are chunks of their own.
    jitter = [0.01, -0.01, 0, 0.01, 0, 0]
    a = steps((3, X, OPEN), (2, STILL, OPEN), (2, jitter, OPEN), (3, X, OPEN))
    assert trend_starts(a).tolist() == [0, 3, 7]


def test_trend_speed_band():
    fast = [1.0, 0, 0, 0, 0, 0]  # 2x the chunk mean: still inside [0.5, 2.0]
    assert trend_starts(steps((3, X, OPEN), (1, fast, OPEN))).tolist() == [0]
    faster = [0.9, 0, 0, 0, 0, 0]
    slow = [0.2, 0, 0, 0, 0, 0]  # 0.4x the chunk mean
    assert trend_starts(steps((3, X, OPEN), (1, slow, OPEN))).tolist() == [0, 3]
    assert trend_starts(steps((1, [0.3, 0, 0, 0, 0, 0], OPEN), (1, faster, OPEN))).tolist() == [0, 1]


def test_trend_gripper_flip_is_a_boundary():
    assert trend_starts(steps((3, X, OPEN), (3, X, CLOSE))).tolist() == [0, 3]
    assert trend_starts(steps((2, STILL, OPEN), (2, STILL, CLOSE))).tolist() == [0, 2]


def test_trend_max_len_splits_in_steps_and_seconds():
    a = steps((45, X, OPEN))
    assert trend_starts(a, fps=20.0).tolist() == [0, 10, 20, 30, 40]  # default 0.5 s = 10 steps
    assert trend_starts(a, fps=10.0).tolist() == [0, 5, 10, 15, 20, 25, 30, 35, 40]  # 5 steps at 10 Hz
    one_s = TrendConfig(max_duration_s=1.0)
    assert trend_starts(a, fps=20.0, config=one_s).tolist() == [0, 20, 40]
    assert trend_starts(a, fps=10.0, config=TrendConfig(max_len=15)).tolist() == [0, 15, 30]
    assert trend_starts(steps((25, STILL, OPEN))).tolist() == [0, 10, 20]  # still chunks are bounded too


def test_trend_rotation_direction_and_onset():
    roll = [0, 0, 0, 0.3, 0, 0]
    pitch = [0, 0, 0, 0, 0.3, 0]
    assert trend_starts(steps((3, roll, OPEN), (3, pitch, OPEN))).tolist() == [0, 3]
    assert trend_starts(steps((3, roll, OPEN), (3, roll, OPEN))).tolist() == [0]
    x_roll = [0.5, 0, 0, 0.3, 0, 0]
    assert trend_starts(steps((3, X, OPEN), (3, x_roll, OPEN))).tolist() == [0, 3]
    no_rot = TrendConfig(check_rot_speed=False)
    assert trend_starts(steps((3, X, OPEN), (3, x_roll, OPEN)), config=no_rot).tolist() == [0]


def test_trend_single_step():
    assert trend_starts(steps((1, X, CLOSE))).tolist() == [0]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"angle_deg": -1.0}, "angle_deg"),
        ({"rot_angle_deg": 200.0}, "rot_angle_deg"),
        ({"speed_ratio": (1.5, 2.0)}, "speed_ratio"),
        ({"speed_ratio": (0.5,)}, "pair"),
        ({"trans_eps": 0.0}, "trans_eps"),
        ({"max_duration_s": None}, "max_duration_s"),
        ({"max_len": 0}, "max_len"),
        ({"max_duration_s": -1.0}, "max_duration_s"),
    ],
)
def test_trend_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrendConfig(**kwargs)


# ------------------------------------------------------------------------------------------------- awe


def open_actions(T: int) -> np.ndarray:
    return steps((T, STILL, OPEN))


def test_awe_straight_line_gives_only_forced_waypoints():
    pos = np.zeros((10, 3))
    pos[:, 0] = np.linspace(0.0, 0.2, 10)
    assert awe_waypoints(pos, open_actions(10)).tolist() == [9]
    assert awe_starts(pos, open_actions(10)).tolist() == [0]
    a = steps((4, STILL, OPEN), (6, STILL, CLOSE))
    assert awe_waypoints(pos, a).tolist() == [3, 9]
    assert awe_starts(pos, a).tolist() == [0, 4]


def l_path() -> np.ndarray:
    # +x for 5 steps of 1 cm, then +y: the corner is frame 5.
    pos = np.zeros((11, 3))
    pos[:6, 0] = np.arange(6) * 0.01
    pos[6:, 0] = 0.05
    pos[6:, 1] = np.arange(1, 6) * 0.01
    return pos


@pytest.mark.parametrize("greedy", [False, True])
def test_awe_l_path_gives_the_corner(greedy):
    cfg = AweConfig(greedy=greedy)
    assert awe_waypoints(l_path(), open_actions(11), config=cfg).tolist() == [5, 10]
    assert awe_starts(l_path(), open_actions(11), config=cfg).tolist() == [0, 6]


def test_awe_large_budget_skips_the_corner():
    # The corner is 0.05 / sqrt(2) = 0.035 m from the diagonal.
    assert awe_waypoints(l_path(), open_actions(11), config=AweConfig(budget=0.04)).tolist() == [10]


def test_awe_rotation_error_adds_waypoint():
    # Straight line, but the rotation about z goes 0 -> 90 deg over 5 frames and back: slerp from the
    # first to the last frame (0 -> 0) misses the turn unless frame 5 is a waypoint.
    pos = np.zeros((11, 3))
    pos[:, 0] = np.linspace(0.0, 0.1, 11)
    yaw = np.r_[np.linspace(0, 90, 6), np.linspace(90, 0, 6)[1:]]
    quat = Rotation.from_euler("z", yaw[:, None], degrees=True).as_quat()  # (11, 4) x, y, z, w
    assert awe_waypoints(pos, open_actions(11)).tolist() == [10]
    assert awe_waypoints(pos, open_actions(11), eef_quat=quat).tolist() == [5, 10]
    assert awe_waypoints(pos, open_actions(11), quat, AweConfig(rot_weight=0.0)).tolist() == [10]


def test_awe_gripper_change_at_step_one():
    a = steps((1, STILL, OPEN), (4, STILL, CLOSE))
    assert awe_waypoints(np.zeros((5, 3)), a).tolist() == [0, 4]
    assert awe_starts(np.zeros((5, 3)), a).tolist() == [0, 1]


def ref_errors(pos, quat, rot_weight, k, i) -> np.ndarray:
    """Independent error of frames k+1 .. i-1 on segment k -> i (numpy + scipy Slerp)."""
    j = np.arange(k + 1, i)
    d = pos[i] - pos[k]
    u = np.clip((pos[j] - pos[k]) @ d / max(d @ d, 1e-300), 0, 1) if d @ d > 0 else np.zeros(len(j))
    err = np.linalg.norm(pos[j] - (pos[k] + u[:, None] * d), axis=1)
    if quat is not None and rot_weight > 0 and len(j):
        interp = Slerp([k, i], Rotation.from_quat(quat[[k, i]]))(j)
        err = err + rot_weight * (interp.inv() * Rotation.from_quat(quat[j])).magnitude()
    return err


def segment_table(pos, quat, rot_weight, budget) -> np.ndarray:
    """ok[k, i]: every frame strictly between k and i is within budget of the segment k -> i."""
    T = len(pos)
    ok = np.zeros((T, T), dtype=bool)
    for k, i in itertools.combinations(range(T), 2):
        ok[k, i] = (ref_errors(pos, quat, rot_weight, k, i) <= budget + 1e-9).all()
    return ok


def fits(ok, waypoints) -> bool:
    # Frame 0 anchors the first segment; a waypoint at 0 itself adds no segment.
    return all(ok[k, i] for k, i in itertools.pairwise([0, *waypoints]) if k < i)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(T=st.integers(2, 9), seed=st.integers(0, 2**31 - 1), use_quat=st.booleans())
def test_awe_dp_is_minimal_and_greedy_is_feasible(T, seed, use_quat):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 0.004, (T, 3)), axis=0)
    rotvec = np.cumsum(rng.normal(0, 0.003, (T, 3)), axis=0)
    quat = Rotation.from_rotvec(rotvec).as_quat() if use_quat else None
    a = open_actions(T)
    a[:, 6] = np.where(rng.random(T) < 0.15, CLOSE, OPEN)
    dp = awe_waypoints(pos, a, quat, AweConfig(budget=0.005)).tolist()
    greedy = awe_waypoints(pos, a, quat, AweConfig(budget=0.005, greedy=True)).tolist()
    forced = sorted({*(gripper_change_indices(a) - 1).tolist(), T - 1})
    ok = segment_table(pos, quat, 1.0, 0.005)
    for wp in (dp, greedy):
        assert set(forced) <= set(wp) and wp == sorted(set(wp))
        assert fits(ok, wp)
    # Brute force over supersets of the forced waypoints, smallest first: none smaller than the DP fits.
    free = [f for f in range(T - 1) if f not in forced]
    best = next(
        len(forced) + r
        for r in range(len(free) + 1)
        if any(fits(ok, sorted([*forced, *extra])) for extra in itertools.combinations(free, r))
    )
    assert len(dp) == best <= len(greedy)


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"budget": -0.1}, "budget"), ({"rot_weight": -1}, "rot_weight")]
)
def test_awe_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AweConfig(**kwargs)


# -------------------------------------------------------------------------------------------- keyframe


def test_keyframe_gripper_change_and_last_frame():
    a = steps((5, X, OPEN), (5, X, CLOSE))
    jv = np.ones((10, 7))
    assert keyframes(a, jv).tolist() == [4, 9]
    assert keyframe_starts(a, jv).tolist() == [0, 5]


def test_keyframe_stop_with_cooldown():
    a = open_actions(20)
    jv = np.ones((20, 7))
    jv[8:11] = 0.05  # a 3-frame stop: one keyframe at its first frame, cooldown swallows the rest
    assert keyframes(a, jv).tolist() == [8, 19]
    jv[8:14] = 0.0  # a 6-frame stop outlasts the cooldown of 4: frames 8 and 13 (PerAct's behaviour)
    assert keyframes(a, jv).tolist() == [8, 13, 19]
    assert keyframes(a, jv, KeyframeConfig(cooldown=10)).tolist() == [8, 19]
    assert keyframe_starts(a, jv).tolist() == [0, 9, 14]


def test_keyframe_stop_needs_unchanged_gripper_and_threshold():
    a = steps((9, STILL, OPEN), (11, STILL, CLOSE))
    jv = np.ones((20, 7))
    jv[9] = 0.0  # stop right at the gripper change: only the gripper keyframe (8) remains
    assert keyframes(a, jv).tolist() == [8, 19]
    jv = np.ones((20, 7))
    jv[14, :6] = 0.0  # one joint still moving: no stop
    jv[14, 6] = 0.2
    assert keyframes(a, jv).tolist() == [8, 19]
    assert keyframes(a, jv, KeyframeConfig(vel_threshold=0.25)).tolist() == [8, 14, 19]


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"vel_threshold": -0.1}, "vel_threshold"), ({"cooldown": -1}, "cooldown")]
)
def test_keyframe_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        KeyframeConfig(**kwargs)


# ---------------------------------------------------------------------------------- properties, all


@st.composite
def episodes(draw):
    """Random episodes: piecewise-constant motion with noise, still runs and gripper flips."""
    seed = draw(st.integers(0, 2**31 - 1))
    T = draw(st.integers(1, 80))
    rng = np.random.default_rng(seed)
    a = np.empty((T, 7))
    t = 0
    grip = OPEN
    while t < T:
        n = int(rng.integers(1, 12))
        kind = rng.random()
        motion = np.zeros(6) if kind < 0.25 else rng.uniform(-1, 1, 6) * rng.choice([0.05, 0.3, 1.0])
        noise = rng.choice([0.0, 0.01, 0.1])
        a[t : t + n, :6] = np.clip(motion + rng.normal(0, noise, (min(n, T - t), 6)), -1, 1)
        if rng.random() < 0.3:
            grip = -grip
        a[t : t + n, 6] = grip
        t += n
    pos = np.cumsum(a[:, :3] * 0.01, axis=0)
    quat = Rotation.from_rotvec(np.cumsum(a[:, 3:6] * 0.02, axis=0)).as_quat()
    jv = np.abs(a[:, [0, 1, 2, 3, 4, 5, 0]]) * rng.uniform(0.5, 2.0)
    fps = draw(st.sampled_from([20.0, 10.0, 7.5]))
    return a, pos, quat, jv, fps


@settings(max_examples=150, deadline=None)
@given(ep=episodes(), method=st.sampled_from(["trend", "awe", "keyframe"]))
def test_partition_properties(ep, method):
    a, pos, quat, jv, fps = ep
    T = len(a)
    starts = compute_starts(method, a, fps, eef_pos=pos, eef_quat=quat, joint_vel=jv)
    assert starts.dtype == np.int64
    validate_partition(starts, T)
    # Every gripper change starts a chunk, so the gripper is constant within each chunk.
    assert set(gripper_change_indices(a).tolist()) <= set(starts.tolist())
    lab = labels_from_starts(starts, T, fps)
    # Sum the per-chunk dt (not the float32 per-frame labels) and compare to T / fps.
    ca = chunk_actions(a, starts, fps)
    assert math.isclose(ca[:, 7].sum(), T / fps, rel_tol=1e-9)
    assert math.isclose(float(lab.chunk_dt[lab.chunk_start].astype(np.float64).sum()), T / fps, rel_tol=1e-5)
    lengths = np.diff(np.append(starts, T))
    np.testing.assert_allclose(ca[:, :6] * lengths[:, None], np.add.reduceat(a[:, :6], starts), atol=1e-9)
    np.testing.assert_array_equal(ca[:, 6], np.where(a[starts, 6] > 0, 1.0, -1.0))
    np.testing.assert_allclose(lab.chunk_time_left[starts], lab.chunk_dt[starts])
    if method == "trend":
        assert lengths.max() <= TrendConfig().max_steps(fps)


# ------------------------------------------------------------------------------------------------ errors


def test_nan_is_located():
    a = open_actions(5)
    a[3, 2] = np.nan
    with pytest.raises(ValueError, match="row 3, column 2"):
        compute_starts("trend", a)
    pos = np.zeros((5, 3))
    pos[1, 0] = np.inf
    with pytest.raises(ValueError, match=r"eef_pos .*row 1, column 0"):
        compute_starts("awe", open_actions(5), eef_pos=pos)


@pytest.mark.parametrize(
    ("actions", "match"),
    [
        (np.zeros(7), "2-D"),
        (np.zeros((5, 6)), "7 columns"),
        (np.zeros((0, 7)), "empty"),
        (np.zeros((2, 3, 7)), "2-D"),
        (np.array([["a"] * 7]), "numeric"),
    ],
)
def test_bad_action_shapes(actions, match):
    with pytest.raises(ValueError, match=match):
        compute_starts("trend", actions)


def test_unknown_method_lists_valid_ones():
    with pytest.raises(ValueError, match="valid methods: trend, awe, keyframe"):
        compute_starts("kmeans", open_actions(3))


def test_missing_proprio_is_named():
    with pytest.raises(ValueError, match="eef_pos"):
        compute_starts("awe", open_actions(3))
    with pytest.raises(ValueError, match="joint_vel"):
        compute_starts("keyframe", open_actions(3))
    with pytest.raises(ValueError, match="joint_vel has 2 rows but actions have 3"):
        compute_starts("keyframe", open_actions(3), joint_vel=np.zeros((2, 7)))


def test_wrong_config_type_and_bad_fps():
    with pytest.raises(TypeError, match="TrendConfig"):
        compute_starts("trend", open_actions(3), config=AweConfig())
    with pytest.raises(ValueError, match="fps"):
        compute_starts("trend", open_actions(3), fps=0.0)


def test_dispatch_matches_direct_calls():
    a = steps((3, X, OPEN), (3, Y, CLOSE))
    pos, jv = np.cumsum(a[:, :3], axis=0) * 0.01, np.ones((6, 7))
    assert compute_starts("trend", a).tolist() == trend_starts(a).tolist() == [0, 3]
    assert compute_starts("awe", a, eef_pos=pos).tolist() == awe_starts(pos, a).tolist()
    assert compute_starts("keyframe", a, joint_vel=jv).tolist() == keyframe_starts(a, jv).tolist()
