"""The compact VLA-4D: its pieces against the paper's formulas, and a real run on a tiny rendered dataset
(record -> render -> annotate chunk -> train -> reload -> closed-loop episode in LIBERO)."""

from __future__ import annotations

import json
import math
import sys

import make_util
import numpy as np
import pytest
import torch

from vla4d_model.config import ModelConfig
from vla4d_model.data import Normalizer, Vocab
from vla4d_model.features import POINT_HIGH, patch_points, resize_image
from vla4d_model.model import VLA4D, FourierFeatures, Fusion, action_loss

# -- fast: the pieces ------------------------------------------------------------------------------


def test_fourier_features_follow_the_formula():
    torch.manual_seed(0)
    ff = FourierFeatures(3, 8, sigma=2.0)
    x = torch.randn(5, 3)
    proj = x @ ff.Wr.T
    want = torch.cat([torch.cos(proj), torch.sin(proj)], -1) / math.sqrt(8)
    assert torch.allclose(ff(x), want)
    # cos^2 + sin^2 = 1 per frequency: |psi(x)|^2 = (d / 2) / d for every x
    assert torch.allclose((ff(x) ** 2).sum(-1), torch.full((5,), 0.5))
    assert ff.Wr.requires_grad  # learnable frequencies


def test_attention_fusion_is_residual_softmax_attention_from_4d_features():
    torch.manual_seed(0)
    cfg = ModelConfig(width=16, heads=2)
    fus = Fusion(cfg)
    f_v, f_4d = torch.randn(2, 7, 16), torch.randn(2, 7, 16)
    q, k, v = fus.q(f_v), fus.k(f_4d), fus.v(f_4d)
    want = f_v + torch.softmax(q @ k.transpose(1, 2) / 4.0, dim=-1) @ v
    assert torch.allclose(fus(f_v, f_4d), want, atol=1e-6)
    for mode in ("concat", "weight", "none"):
        out = Fusion(ModelConfig(width=16, heads=2, fusion=mode))(f_v, f_4d)
        assert out.shape == f_v.shape
    assert torch.equal(Fusion(ModelConfig(width=16, heads=2, fusion="none"))(f_v, f_4d), f_v)
    assert torch.equal(
        Fusion(ModelConfig(width=16, heads=2, fusion="weight"))(f_v, f_4d), f_v
    )  # alpha starts at 0


def test_ablation_switches_change_the_network():
    def names(cfg):
        return {n for n, _ in VLA4D(cfg, 10).named_parameters()}

    full = names(ModelConfig())
    assert "space_time.spatial.Wr" in full and "space_time.temporal.Wr" in full and "fusion.q.weight" in full
    assert not any(n.startswith("space_time") for n in names(ModelConfig(fusion="none")))
    assert "space_time.spatial.Wr" not in names(ModelConfig(spatial=False))
    assert "space_time.temporal.Wr" not in names(ModelConfig(temporal=False))
    assert not any(n.startswith("proprio") for n in names(ModelConfig(proprio=False)))
    with pytest.raises(ValueError, match="fusion"):
        ModelConfig(fusion="sum")
    with pytest.raises(ValueError, match="spatial or temporal"):
        ModelConfig(spatial=False, temporal=False)
    with pytest.raises(ValueError, match="multiple of patch"):
        ModelConfig(image_size=60)
    assert "dt" not in action_loss(torch.zeros(2, 8), torch.ones(2, 8), use_dt=False)
    assert float(action_loss(torch.zeros(2, 8), torch.ones(2, 8))["total"]) == pytest.approx(4.0)


def test_forward_shapes_with_history_and_padding_words():
    torch.manual_seed(0)
    cfg = ModelConfig(history=3, width=32, heads=2, layers=1)
    m = VLA4D(cfg, 12)
    b, f, v, g = 2, 3, 2, cfg.grid**2
    out = m(
        torch.randint(0, 255, (b, f, v, 3, 64, 64), dtype=torch.uint8),
        torch.randn(b, f, v, g, 3),
        torch.rand(b, f),
        torch.randn(b, 9),
        torch.tensor([[2, 3, 0, 0], [4, 5, 6, 0]]),
    )
    assert out.shape == (2, 8) and torch.isfinite(out).all()


def test_patch_points_of_a_camera_looking_down_at_a_table():
    """A camera 1 m above a table top at z = 0.8 looking straight down: every patch's point lies on the
    table."""
    h = w = 128
    f = 0.5 * h / math.tan(math.radians(45) / 2)
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # OpenCV axes: z forward = world down
    T[:3, 3] = [0.1, 0.0, 1.8]
    depth = np.full((h, w), 1.0, np.float32)
    pts = patch_points(depth, K, T, grid=4)
    assert pts.shape == (16, 3) and np.allclose(pts[:, 2], 0.8, atol=1e-6)
    assert pts[0, 0] < pts[3, 0] and pts[0, 1] > pts[12, 1]  # row-major: x grows along a row, y down the rows
    far = patch_points(np.full((h, w), 500.0, np.float32), K, T, grid=4)  # the sky box: clipped to the box
    assert (far <= POINT_HIGH + 1e-6).all() and (far >= -POINT_HIGH - 1.0).all()
    with pytest.raises(ValueError, match="grid"):
        patch_points(np.ones((100, 100)), K, T, grid=8)
    img = resize_image(np.zeros((128, 128, 3), np.uint8), 64)
    assert img.shape == (3, 64, 64) and img.dtype == np.uint8


def _looking_down(h: int = 64):
    f = 0.5 * h / math.tan(math.radians(45) / 2)
    K = np.array([[f, 0, h / 2], [0, f, h / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [0.1, 0.0, 1.8]
    return K, T


def test_a_run_saved_before_a_new_model_switch_still_resumes_and_counts_as_trained():
    """A training state or policy written before a ModelConfig field existed (its default being the old
    behaviour) matches today's key for that default and only for it, so a long run resumes across the
    upgrade instead of being refused as another run."""
    from dataclasses import asdict

    from vla4d_model.train import TrainConfig, comparable

    plain = json.loads(json.dumps(asdict(TrainConfig(dataset=".", out=".")), default=str))
    key = {**plain, "cache": {"grid": 4}}
    old = json.loads(json.dumps(key))
    del old["model"]["point_sub"]  # written before the switch
    assert comparable(old) == comparable(key)
    newer = json.loads(json.dumps(asdict(TrainConfig(dataset=".", out=".", model=ModelConfig(point_sub=2))),
                                  default=str))
    assert comparable(old) != comparable({**newer, "cache": {"grid": 4}})


def test_a_cache_of_other_preprocessing_is_refused_not_rebuilt_under_its_readers(tmp_path):
    """An explicit --cache that holds this dataset's cache of another grid (a run reading it may be going) is
    refused naming what differs, and left as it is; a cache of an older dataset or cache version is
    rebuilt."""
    from vla4d_model.data import CACHE_VERSION, DatasetError, _refuse_other_preprocessing

    cache = tmp_path / "cache"
    cache.mkdir()
    old = {"version": CACHE_VERSION, "dataset": "sha256:aa", "cameras": ["agentview", "wrist"],
           "image_size": 64, "grid": 4, "point_pool": "workspace_mean"}
    (cache / "meta.json").write_text(json.dumps({"key": old}))
    with pytest.raises(DatasetError, match=r"meta\.json: .*other preprocessing \(grid 4 \(needed: 8\)\)"):
        _refuse_other_preprocessing(cache, {**old, "grid": 8})
    assert json.loads((cache / "meta.json").read_text())["key"] == old
    _refuse_other_preprocessing(cache, {**old, "dataset": "sha256:bb", "grid": 8})  # re-rendered: rebuild
    _refuse_other_preprocessing(cache, {**old, "version": CACHE_VERSION + 1})  # new cache format: rebuild
    _refuse_other_preprocessing(tmp_path / "none", old)  # nothing there yet


def test_sub_patch_points_are_each_tokens_own_finer_points():
    """`point_sub=2`: the points are computed on a grid twice as fine, and each token reads exactly the four
    sub-patch points inside its own patch (their clipped mean is its one-point value); the network runs on
    them with as many tokens as before."""
    from vla4d_model.model import token_points

    K, T = _looking_down()
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.8, 1.2, (64, 64)).astype(np.float32)  # uneven, so every sub-patch differs
    cfg = ModelConfig(point_sub=2, width=32, heads=2, layers=1)
    assert cfg.grid == 4 and cfg.point_grid == 8
    fine = patch_points(depth, K, T, grid=cfg.point_grid, pool="clip_mean")  # (64, 3), row-major 8 x 8
    coarse = patch_points(depth, K, T, grid=cfg.grid, pool="clip_mean")  # (16, 3)
    tok = token_points(torch.from_numpy(fine)[None, None, None], cfg)[0, 0, 0].numpy()  # (16, 12)
    assert tok.shape == (16, 12)
    for i in range(4):
        for j in range(4):
            own = fine.reshape(8, 8, 3)[2 * i : 2 * i + 2, 2 * j : 2 * j + 2].reshape(4, 3)
            assert np.array_equal(tok[4 * i + j].reshape(4, 3), own)
            assert np.allclose(own.mean(axis=0), coarse[4 * i + j], atol=1e-5)
    assert torch.equal(token_points(torch.from_numpy(coarse)[None, None, None], ModelConfig()),
                       torch.from_numpy(coarse)[None, None, None])  # point_sub=1: unchanged
    m = VLA4D(cfg, 12)
    out = m(torch.randint(0, 255, (2, 1, 2, 3, 64, 64), dtype=torch.uint8), torch.randn(2, 1, 2, 64, 3),
            torch.rand(2, 1), torch.randn(2, 9), torch.tensor([[2, 3], [4, 0]]))
    assert out.shape == (2, 8) and torch.isfinite(out).all()
    with pytest.raises(ValueError, match="point_sub"):
        ModelConfig(point_sub=0)


def test_workspace_pooling_leaves_far_background_out_of_a_patch_point():
    """A patch half on the table (z = 0.8) and half on the sky box (500 m away): the workspace mean is the
    table half's point, where the clipped mean is dragged to the box's edge; a patch of sky only falls back
    to the clipped mean."""
    K, T = _looking_down()
    depth = np.full((64, 64), 1.0, np.float32)
    depth[:, :8] = 500.0  # the left half of the first patch column
    depth[:16, :16] = 500.0  # patch 0 is all sky
    ws = patch_points(depth, K, T, grid=4, pool="workspace_mean")
    clip = patch_points(depth, K, T, grid=4, pool="clip_mean")
    assert np.allclose(ws[4:, 2][::4], 0.8, atol=1e-6)  # column 0, rows 1-3: the table half only
    assert np.all(clip[4:, 2][::4] < 0.5)  # clipped sky pixels (z = -0.5) averaged in: (0.8 - 0.5) / 2
    assert np.allclose(ws[0], clip[0]) and np.allclose(ws[1:4], clip[1:4])  # no table pixel / no sky pixel
    with pytest.raises(ValueError, match="point pool"):
        patch_points(depth, K, T, grid=4, pool="median")


def test_proprio_has_one_sign_per_rotation_and_is_standardised_on_training_frames(tmp_path):
    from vla4d_model.data import training_stats
    from vla4d_model.features import proprio_features

    q = np.array([0.1, -0.2, 0.3, -0.9])
    a = np.r_[0.5, 0.1, 1.0, q, 0.04, -0.04]
    b = np.r_[0.5, 0.1, 1.0, -q, 0.04, -0.04]
    assert np.allclose(proprio_features(a), proprio_features(b)) and proprio_features(a)[6] > 0
    # a tiny cache: episode 0 (train) near 0, episode 1 (held out) far away
    n = 10
    episode = np.r_[np.zeros(n, np.int64), np.ones(n, np.int64)]
    state = np.zeros((2 * n, 9), np.float32)
    state[:, 6] = 1.0
    state[n:, 0] = 100.0
    command = np.zeros((2 * n, 7), np.float32)
    command[n:, 0] = 50.0
    for name, arr in {
        "episode": episode,
        "state": state,
        "command": command,
        "time_left": np.full(2 * n, 0.1, np.float32),
    }.items():
        np.save(tmp_path / f"{name}.npy", arr)
    (tmp_path / "meta.json").write_text(json.dumps({"tasks": ["pick the bowl"], "task_indices": [0]}))
    _, norm = training_stats(tmp_path, ModelConfig(), episodes=[0])
    assert norm.mean[0] == 0.0 and norm.state_mean[0] == 0.0  # the held-out episode shaped nothing
    _, everything = training_stats(tmp_path, ModelConfig())
    assert everything.state_mean[0] == 50.0
    assert np.allclose(norm.encode_state(state[:n])[:, :3], 0.0)
    back = Normalizer.from_dict(json.loads(json.dumps(norm.to_dict())))
    assert back == norm
    _, raw = training_stats(tmp_path, ModelConfig(proprio_norm=False), episodes=[0])
    assert raw.state_mean is None and np.array_equal(raw.encode_state(state), state)


def test_time_from_now_ignores_the_episode_clock_and_keeps_the_history_offsets():
    """time_origin="now": the network sees each frame's time relative to the current frame, so the same
    frames at another point of the episode give the same actions (no clock to replay a trajectory by); from
    the episode start they differ."""
    torch.manual_seed(0)
    b = 3
    for history in (1, 3):
        x = {
            "images": torch.randint(0, 255, (b, history, 2, 3, 32, 32), dtype=torch.uint8),
            "points": torch.randn(b, history, 2, 4, 3),
            "times": torch.tensor([[0.5 * k for k in range(history)]] * b) + 1.0,
            "state": torch.randn(b, 9),
            "words": torch.randint(2, 10, (b, 24)),
        }
        later = {**x, "times": x["times"] + 7.5}
        for origin, same in (("now", True), ("episode", False)):
            torch.manual_seed(1)
            cfg = ModelConfig(**{**SMALL, "image_size": 32, "history": history, "time_origin": origin})
            m = VLA4D(cfg, vocab_size=12).eval()
            with torch.no_grad():
                a, c = m(**x), m(**later)
            assert torch.allclose(a, c, atol=1e-6) == same, (history, origin)
    with pytest.raises(ValueError, match="time_origin"):
        ModelConfig(time_origin="start")


def test_a_policy_json_from_before_the_new_switches_loads_with_its_own_behaviour():
    old = ModelConfig().to_dict()
    for k in ("point_pool", "fusion_identity", "proprio_norm", "time_origin"):
        old.pop(k)
    cfg = ModelConfig.from_dict(old)
    assert (cfg.point_pool, cfg.fusion_identity, cfg.proprio_norm, cfg.time_origin) == (
        "clip_mean",
        False,
        False,
        "episode",
    )
    assert ModelConfig.from_dict(ModelConfig().to_dict()) == ModelConfig()


def test_fusion_identity_lets_a_token_find_its_own_point():
    """Blank images and one 3D point for every patch: without identity every token's keys and values are
    alike, so attention adds the same vector to each; with it, what attention adds differs per patch."""
    torch.manual_seed(0)
    added = {}
    for ident in (False, True):
        model = VLA4D(ModelConfig(**{**SMALL, "fusion_identity": ident}), vocab_size=5)
        model.patch_pos.data.normal_(0.0, 1.0)  # patch embeddings as training makes them, not near zero
        seen = {}
        model.fusion.register_forward_hook(lambda m, inp, out, seen=seen: seen.update(fv=inp[0], out=out))
        g2 = model.cfg.grid**2
        model(
            torch.zeros(1, 1, 2, 3, 64, 64, dtype=torch.uint8),
            torch.ones(1, 1, 2, g2, 3),
            torch.zeros(1, 1),
            torch.zeros(1, 9),
            torch.tensor([[2, 3]]),
        )
        added[ident] = (seen["out"] - seen["fv"])[0]  # (tokens, width)
    assert torch.allclose(added[False], added[False][:1].expand_as(added[False]), atol=1e-6)
    assert (added[True] - added[True][:1]).abs().max() > 1e-3


def test_random_shift_is_a_seeded_edge_padded_crop():
    from vla4d_model.train import _step_generator, random_shift

    imgs = torch.randint(0, 255, (3, 2, 2, 3, 16, 16), dtype=torch.uint8)
    a = random_shift(imgs, 2, _step_generator(0, 5))
    assert a.shape == imgs.shape and a.dtype == torch.uint8
    assert torch.equal(a, random_shift(imgs, 2, _step_generator(0, 5)))  # same seed and step, same shifts
    assert not torch.equal(a, random_shift(imgs, 2, _step_generator(0, 6)))
    padded = torch.nn.functional.pad(imgs[0, :, 0].float(), (2, 2, 2, 2), mode="replicate").to(torch.uint8)
    crops = [padded[..., y : y + 16, x : x + 16] for y in range(5) for x in range(5)]
    assert any(torch.equal(a[0, :, 0], c) for c in crops)  # both history frames moved by one shift


def test_evaluation_refuses_a_policy_of_another_frame_rate(tmp_path):
    from vla4d_model.evaluate import check_executable
    from vla4d_model.policy import Policy

    policy = Policy(ModelConfig(**SMALL), Vocab(("a",)), Normalizer((0.0,) * 6, (1.0,) * 6, 0.1))
    policy.provenance = {"dataset_fps": 20.0, "action_convention": "osc_pose_delta_per_step_held_for_dt"}
    check_executable(policy, tmp_path)
    policy.provenance["dataset_fps"] = 10.0
    with pytest.raises(ValueError, match="trained on a 10 fps dataset"):
        check_executable(policy, tmp_path)
    policy.provenance = {"dataset_fps": 20.0, "action_convention": "absolute_pose"}
    with pytest.raises(ValueError, match="absolute_pose"):
        check_executable(policy, tmp_path)


def test_an_evaluation_stopped_part_way_has_covered_every_task_evenly():
    """Episodes run init state by init state across the tasks: the first 30 of 10 tasks x 50 are init states
    0-2 of every task, so a running rate read at a session's end is not one task's rate."""
    from vla4d_model.evaluate import episode_order

    order = episode_order(list(range(10)), 50)
    assert sorted(order) == [(t, i) for t in range(10) for i in range(50)]  # each episode once
    first = order[:30]
    assert {t for t, _ in first} == set(range(10)) and {i for _, i in first} == {0, 1, 2}


def test_input_reliance_finds_the_inputs_a_network_uses_and_only_those():
    """Permutation importance on a network that reads only the proprioception (the shortcut the suite models
    of 2026-12-17 took): shuffling the state moves its actions, shuffling any other input moves nothing."""
    from vla4d_model.reliance import INPUTS, fed_inputs, permutation_reliance

    gen = torch.Generator().manual_seed(0)
    b = 64
    batch = {
        "images": torch.randint(0, 255, (b, 1, 2, 3, 8, 8), generator=gen, dtype=torch.uint8),
        "points": torch.randn(b, 1, 2, 4, 3, generator=gen),
        "times": torch.rand(b, 1, generator=gen),
        "state": torch.randn(b, 9, generator=gen),
        "words": torch.randint(0, 20, (b, 24), generator=gen),
    }
    w = torch.randn(9, 8, generator=gen)

    def proprio_only(images, points, times, state, words):
        return state @ w  # (B, 7 + 1): dx, dtheta, grip, dt from the state alone

    batch["target"] = proprio_only(**{k: batch[k] for k in INPUTS}) + 0.1
    r = permutation_reliance(proprio_only, batch, seed=0)
    assert r["samples"] == b and r["error"]["spatial"] == pytest.approx(0.1, abs=1e-4)
    assert r["shuffled"]["state"]["spatial_change"] > 0.5 and r["shuffled"]["state"]["grip_flips"] > 0.2
    for name in ("images", "points", "times", "words"):
        assert r["shuffled"][name] == {"spatial_change": 0.0, "grip_flips": 0.0, "dt_change": 0.0}

    def images_only(images, points, times, state, words):
        return images.float().flatten(1)[:, :8] / 255

    r = permutation_reliance(images_only, batch, seed=0)
    assert r["shuffled"]["images"]["spatial_change"] > 0.1 and r["shuffled"]["state"]["spatial_change"] == 0.0
    fed = fed_inputs(ModelConfig(fusion="none", proprio=False))
    assert fed == {"images": True, "points": False, "times": False, "state": False, "words": True}


def test_validation_episodes_last_or_spread_over_a_suites_tasks():
    from vla4d_model.train import pick_validation

    suite = list(range(500))  # 10 tasks x 50 episodes, in task order as vla4d build merges them
    assert pick_validation(suite, 10, "last") == list(range(490, 500))  # all of task 9
    spread = pick_validation(suite, 10, "spread")
    assert sorted({e // 50 for e in spread}) == list(range(10)) and len(set(spread)) == 10  # one per task
    assert pick_validation(suite, 0, "spread") == [] and pick_validation([3, 7], 2, "spread") == [3, 7]


def test_normalizer_and_vocab_round_trip():
    rng = np.random.default_rng(0)
    cmd = np.c_[rng.normal(0, 0.3, (50, 6)), np.where(rng.random(50) > 0.5, 1.0, -1.0)]
    dt = rng.uniform(0.05, 1.0, 50)
    norm = Normalizer.fit(cmd, dt)
    back_cmd, back_dt = norm.decode(norm.encode(cmd, dt))
    assert back_cmd.shape == (50, 1, 7)
    back_cmd = back_cmd[:, 0]
    assert np.allclose(back_cmd[:, :6], np.clip(cmd[:, :6], -1, 1), atol=1e-5) and np.array_equal(
        back_cmd[:, 6], cmd[:, 6]
    )
    assert np.allclose(back_dt, dt, atol=1e-6)
    assert Normalizer.from_dict(json.loads(json.dumps(norm.to_dict()))) == norm
    vocab = Vocab.build(["pick up the black bowl", "put the bowl on the plate"])
    ids = vocab.encode("Pick up the red bowl", 6)
    assert (
        ids.tolist()[:4]
        == [vocab.words.index("pick") + 2, vocab.words.index("up") + 2, vocab.words.index("the") + 2, 1]
        and ids[-1] == 0
    )  # unknown word 1, padding 0


def _eval_folder(root, name, suite, outcomes, fusion="attention"):
    """A finished evaluation folder as `vla4d-model eval --out` writes it, with its checkpoint's
    policy.json."""
    from dataclasses import asdict

    from vla4d_model.evaluate import RUN_FILE, Episode
    from vla4d_model.results import summarize

    ckpt, out = root / f"policy_{name}", root / f"policy_{name}" / "eval"
    out.mkdir(parents=True)
    (ckpt / "policy.json").write_text(
        json.dumps(
            {"config": {**ModelConfig().__dict__, "fusion": fusion, "cameras": ["agentview", "wrist"]}}
        )
    )
    eps = [
        Episode(t, i, ok, 100 if ok else 220, 5.0 if ok else None, 40, 1.0) for (t, i), ok in outcomes.items()
    ]
    (out / RUN_FILE).write_text(json.dumps({"suite": suite, "max_steps": None}))
    (out / "results.json").write_text(
        json.dumps(
            {
                "config": {"checkpoint": str(ckpt), "suite": suite},
                "summary": summarize(eps),
                "episodes": [asdict(e) for e in eps],
            }
        )
    )
    return out


def test_compare_pairs_episodes_and_tests_the_difference(tmp_path):
    """Two evaluations of the same 20 episodes: labelled by their config difference, paired by episode, and
    the discordant pairs tested exactly (6 solved only by the first, 0 only by the second: p = 2 / 2^6)."""
    from typer.testing import CliRunner

    from vla4d_model.cli import app
    from vla4d_model.compare import CompareError, compare, mcnemar_exact

    keys = [(t, i) for t in range(2) for i in range(10)]
    full = {k: n < 10 for n, k in enumerate(keys)}  # 10 of 20
    none = {k: n < 4 for n, k in enumerate(keys)}  # 4 of 20, all among the first's successes
    a = _eval_folder(tmp_path, "a", "libero_spatial", full)
    b = _eval_folder(tmp_path, "b", "libero_spatial", none, fusion="none")
    result = compare([a, b])
    assert [r["label"] for r in result["runs"]] == ["fusion=attention", "fusion=none"]
    assert [r["summary"]["overall"]["success_rate"] for r in result["runs"]] == [50.0, 20.0]
    pair = result["paired"][0]
    assert (pair["both"], pair["neither"], pair["only fusion=attention"], pair["only fusion=none"]) == (
        4,
        10,
        6,
        0,
    )
    assert pair["mcnemar_p"] == 0.0312 and mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    res = CliRunner().invoke(app, ["compare", str(a), str(b), "--out", str(tmp_path / "cmp")])
    assert res.exit_code == 0, res.output
    assert "| fusion=none | 20 | 20.0 |" in res.output and "p = 0.0312" in res.output
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 1000
    ct = pair["completion_time_diff_s"]  # both solved 4 episodes, each in 5.0 s
    assert ct == {"n": 4, "mean": 0.0, "ci95": [0.0, 0.0]} and pair["paired_episodes"] == 20
    # A run of fewer episodes (e.g. an ablation row on 19 init states) is paired on the ones it shares.
    fewer = _eval_folder(tmp_path, "c", "libero_spatial", {k: True for k in keys[:-1]})
    part = compare([a, fewer])["paired"][0]
    # p = 2 / 2**9 kept to three significant figures (rounding to 4 decimals read small p as 0.0)
    assert part["paired_episodes"] == 19 and part["both"] == 10 and part["mcnemar_p"] == 0.00391
    # Runs sharing no episode, of another suite, or without results are refused, naming the folder.
    other = _eval_folder(tmp_path, "e", "libero_spatial", {(5, 0): True})
    with pytest.raises(CompareError, match=r"policy_e/eval: no episode \(task, init state\) in common"):
        compare([a, other])
    goal = _eval_folder(tmp_path, "d", "libero_goal", full)
    with pytest.raises(CompareError, match="policy_d/eval: suite 'libero_goal'"):
        compare([a, goal])
    res = CliRunner().invoke(app, ["compare", str(a), str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "nothing/results.json: not found" in res.output
    # Our own held-out layouts (vla4d-model eval --layout-seed) are other episodes than the benchmark's under
    # the same (task, index): never paired with them.
    val = _eval_folder(tmp_path, "v", "libero_spatial", full)
    (val / "eval_run.json").write_text(json.dumps({"suite": "libero_spatial", "max_steps": None,
                                                    "starts": "layouts seed 1"}))
    with pytest.raises(CompareError, match=r"policy_v/eval: starts 'layouts seed 1', but .* 'benchmark init"):
        compare([a, val])
    from vla4d_model.evaluate import EvalConfig

    with pytest.raises(ValueError, match="layout_seed 0 is the demos' base seed"):
        EvalConfig(checkpoint=a, layout_seed=0)
    with pytest.raises(ValueError, match="layout_scale widens vla4d's own layouts: give a layout_seed"):
        EvalConfig(checkpoint=a, layout_scale=1.75)
    from vla4d_model.evaluate import run_key

    # widened own layouts are other episodes again: their own run key, never paired with the narrow ones
    narrow = run_key(EvalConfig(checkpoint=a, layout_seed=1), sha256="x")
    wide = run_key(EvalConfig(checkpoint=a, layout_seed=1, layout_scale=1.75), sha256="x")
    assert narrow["starts"] == "layouts seed 1" and wide["starts"] == "layouts seed 1, regions x1.75"


# -- slow: the real thing on a tiny rendered dataset -------------------------------------------------


SMALL = {"width": 32, "heads": 2, "layers": 1, "fourier_dim": 16}


@pytest.mark.slow
def test_train_learns_saves_and_reloads_deterministically(chunked, tmp_path):
    from vla4d_model.data import DatasetError, build_cache
    from vla4d_model.policy import Policy
    from vla4d_model.train import TrainConfig, train

    cfg = TrainConfig(
        dataset=chunked,
        out=tmp_path / "a",
        model=ModelConfig(**SMALL),
        cache=tmp_path / "cache",
        steps=200,
        batch_size=8,
        lr=3e-3,
        warmup=5,
        val_episodes=1,
        val_every=100,
        threads=1,
        progress=False,
    )
    summary = train(cfg)
    assert (
        summary["episodes"] == {"train": 1, "val": 1}
        and summary["train_frames"] + summary["val_frames"] == 26
    )
    assert summary["final_loss"] < 0.6 * summary["first_loss"]  # it fits the training episode
    assert (tmp_path / "a" / "loss.png").stat().st_size > 1000 and summary["final_val"] is not None
    # The same dataset, config and seed: the same weights, byte for byte (the cache is reused).
    train(TrainConfig(**{**cfg.__dict__, "out": tmp_path / "b"}))
    assert (tmp_path / "a" / "model.safetensors").read_bytes() == (
        tmp_path / "b" / "model.safetensors"
    ).read_bytes()
    record = json.loads((tmp_path / "a" / "policy.json").read_text())
    assert (
        record["provenance"]["observation_size"] == [128, 128] and record["config"]["fusion"] == "attention"
    )
    assert record["provenance"]["render_reflection"] is True  # rendered with LIBERO's mirror reflections
    # A reloaded policy predicts what the trained one does.
    pol = Policy.load(tmp_path / "a")
    from vla4d_model.data import Samples

    data = Samples(tmp_path / "cache", pol.cfg, pol.vocab, pol.norm)
    b = torch.utils.data.default_collate([data[i] for i in range(4)])
    with torch.no_grad():
        p1 = pol.model(b["images"], b["points"], b["times"], b["state"], b["words"])
        p2 = Policy.load(tmp_path / "b").model(b["images"], b["points"], b["times"], b["state"], b["words"])
    assert torch.equal(p1, p2)
    # An unchunked dataset is refused with the file and the missing keys.
    with pytest.raises(DatasetError, match=r"info\.json: missing feature\(s\) chunk\.start.*annotate chunk"):
        build_cache(chunked.parent / "rendered", tmp_path / "c2", ModelConfig(**SMALL), progress=False)


def test_default_caches_of_different_preprocessing_never_share_a_folder(tmp_path):
    """A `--patch 8` run beside a default one (or grid rows of other point pooling) must not rebuild, and so
    delete, the other's cache: the default cache path differs wherever the cache key does, and the defaults
    keep the plain `<dataset>.cache-64px` name."""
    from vla4d_model.data import default_cache

    ds = tmp_path / "vla4d_libero_spatial_chunked"
    configs = [ModelConfig(), ModelConfig(patch=8), ModelConfig(point_pool="clip_mean"),
               ModelConfig(cameras=("agentview",)), ModelConfig(image_size=128, patch=32)]
    paths = [default_cache(ds, c) for c in configs]
    assert paths[0].name == "vla4d_libero_spatial_chunked.cache-64px"
    assert len(set(paths)) == len(paths), paths
    # Configs that differ only outside the cache key (the network) share the cache; so do two that need the
    # same points (8 x 8 per view: 8 px patches, or 16 px patches with 2 x 2 sub-patch points).
    assert default_cache(ds, ModelConfig(point_sub=2)) == paths[1]
    assert default_cache(ds, ModelConfig(layers=2, proprio=True, action_horizon=8)) == paths[0]


@pytest.mark.slow
def test_interrupted_cache_build_resumes_to_the_same_arrays(chunked, tmp_path, monkeypatch):
    """A feature-cache build killed mid-way leaves only a .partial folder and, rerun, decodes just the
    episodes
    it had not written, ending with the same arrays as an uninterrupted build (and as one decoded by 2
    workers),
    and those arrays are what LeRobotDataset gives frame by frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from vla4d_data import schema as C
    from vla4d_data.render.lerobot_io import EpisodeReadError, read_episode
    from vla4d_model import data as data_mod

    cfg = ModelConfig(**SMALL)
    whole = data_mod.build_cache(chunked, tmp_path / "whole", cfg, progress=False)
    # The cache holds, per frame, the model's inputs computed from LeRobotDataset's own frame-by-frame read.
    ds = LeRobotDataset("vla4d/check", root=chunked, depth_output_unit="m", return_uint8=True)
    images, points = np.load(whole / "images.npy"), np.load(whole / "points.npy")
    assert images.shape[0] == len(ds) == 26
    for i in (0, 13, 14, 25):  # first and last frames of both episodes (14 and 12 frames)
        item = ds[i]
        for c, cam in enumerate(cfg.cameras):
            img, pts = data_mod.view_inputs(
                item[C.image_key(cam)].permute(1, 2, 0).numpy(),
                item[C.depth_key(cam)][0].numpy(),
                item[C.intrinsics_key(cam)].numpy(),
                item[C.extrinsics_key(cam)].numpy(),
                cfg.image_size,
                cfg.grid,
                cfg.point_pool,
            )
            assert np.array_equal(images[i, c], img) and np.array_equal(points[i, c], pts), (i, cam)
    assert np.array_equal(np.load(whole / "episode.npy"), [0] * 14 + [1] * 12)
    whole_ep = read_episode(ds, 1)  # every key of a whole-episode read is the frame-by-frame read, stacked
    for j in range(12):
        item = ds[14 + j]
        assert whole_ep[C.TASK] == item[C.TASK]
        for k, v in item.items():
            if k != C.TASK:
                assert torch.equal(whole_ep[k][j], v), (j, k)
    with pytest.raises(EpisodeReadError, match="all its episodes"):
        read_episode(LeRobotDataset("vla4d/check", root=chunked, episodes=[1]), 1)

    monkeypatch.setattr(data_mod, "PROGRESS_EVERY", 5)
    real, calls = data_mod.view_inputs, [0]

    def counting(*args, **kwargs):
        calls[0] += 1
        if (
            calls[0] == 2 * 15 + 1
        ):  # two views per frame: dies in frame 15 (episode 1), after the checkpoint at 14
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(data_mod, "view_inputs", counting)
    with pytest.raises(KeyboardInterrupt):
        data_mod.build_cache(chunked, tmp_path / "cut", cfg, progress=False)
    assert not (tmp_path / "cut").exists()
    record = json.loads((tmp_path / "cut.partial" / "progress.json").read_text())
    assert (record["episodes_done"], record["done"]) == (1, 14)
    calls[0] = -(10**6)  # no more interruptions; count the resumed run's decodes
    data_mod.build_cache(chunked, tmp_path / "cut", cfg, progress=False)
    assert calls[0] + 10**6 == 2 * (26 - 14) and not (tmp_path / "cut.partial").exists()
    names = sorted(p.name for p in whole.iterdir())
    assert names == sorted(p.name for p in (tmp_path / "cut").iterdir()) and "progress.json" not in names
    par = data_mod.build_cache(
        chunked, tmp_path / "par", cfg, workers=2, progress=False
    )  # 2 decoding processes
    for name in names:  # the arrays and meta.json (same dataset, same key), byte for byte
        assert (
            (whole / name).read_bytes() == (tmp_path / "cut" / name).read_bytes() == (par / name).read_bytes()
        ), name


@pytest.mark.slow
def test_a_cache_asked_for_while_another_process_builds_it_waits_and_reuses_it(
    chunked, tmp_path, monkeypatch
):
    """Two trainings started together on one dataset (grid rows side by side) must not both write the same
    cache: the second waits on the cache's lock, names who holds it, and then uses the finished cache."""
    import fcntl
    import io
    import os
    import threading

    from vla4d_model import data as data_mod

    cfg = ModelConfig(**SMALL)
    cache = tmp_path / "cache"
    builds, waiting = [], threading.Event()
    real_build = data_mod._build

    def counting_build(*args, **kwargs):
        builds.append(threading.current_thread().name)
        return real_build(*args, **kwargs)

    class Stderr(io.StringIO):
        def write(self, text: str) -> int:
            if "waiting for it" in text:
                waiting.set()
            return super().write(text)

    err = Stderr()
    monkeypatch.setattr(data_mod, "_build", counting_build)
    monkeypatch.setattr(sys, "stderr", err)
    got: list = []
    with open(tmp_path / "cache.lock", "a+") as held:  # "another process" (another open file description)
        fcntl.flock(held, fcntl.LOCK_EX)
        held.write(f"pid {os.getpid()}\n")
        held.flush()
        second = threading.Thread(
            target=lambda: got.append(data_mod.build_cache(chunked, cache, cfg, progress=False)),
            name="second",
        )
        second.start()
        assert waiting.wait(120), "the second builder did not wait on the lock"
        assert not cache.exists() and not (tmp_path / "cache.partial").exists()
        key = data_mod._cache_key(chunked, cfg)
        info = json.loads((chunked / "meta" / "info.json").read_text())
        data_mod._build(chunked, cache, cfg, info, key, 0, False)  # the holder builds it
        fcntl.flock(held, fcntl.LOCK_UN)
    second.join(120)
    assert got == [cache] and builds == ["MainThread"], builds  # reused, not rebuilt
    assert f"feature cache {cache}: pid {os.getpid()} holds" in err.getvalue()
    assert data_mod.build_cache(chunked, cache, cfg, progress=False) == cache and len(builds) == 1


@pytest.mark.slow
def test_reliance_command_measures_a_trained_checkpoint_on_its_dataset(chunked, tmp_path):
    """`vla4d-model reliance POLICY DATASET --out D` on a real (briefly) trained checkpoint without
    proprioception: the table and JSON are written, the state is reported as not fed and its shuffling moves
    nothing, the images are fed."""
    from typer.testing import CliRunner

    from vla4d_model.cli import app
    from vla4d_model.train import TrainConfig, train

    cache = tmp_path / "cache"
    train(
        TrainConfig(
            dataset=chunked,
            out=tmp_path / "pol",
            model=ModelConfig(**{**SMALL, "proprio": False}),
            cache=cache,
            steps=3,
            batch_size=4,
            threads=1,
            progress=False,
        )
    )
    args = [str(tmp_path / "pol"), str(chunked), "--samples", "16", "--cache", str(cache)]
    res = CliRunner().invoke(app, ["reliance", *args, "--out", str(tmp_path / "rel")])
    assert res.exit_code == 0, res.output
    assert "| proprioception | no | 0.0 |" in res.output
    r = json.loads((tmp_path / "rel" / "reliance.json").read_text())
    assert r["samples"] == 16 and r["fed"]["images"] and not r["fed"]["state"]
    assert r["shuffled"]["state"]["spatial_change"] == 0.0
    bad = CliRunner().invoke(app, ["reliance", str(tmp_path / "nothing"), str(chunked)])
    assert bad.exit_code == 2 and "not a vla4d policy checkpoint" in bad.output


@pytest.mark.slow
def test_interrupted_training_resumes_to_the_same_weights(chunked, tmp_path, monkeypatch):
    """Killed after its step-20 state was saved, a rerun continues from step 20 and ends byte-identical to an
    uninterrupted run; a saved state of another config is refused, naming the file and what differs."""
    from vla4d_model import train as train_mod
    from vla4d_model.train import STATE_FILE, TrainConfig, train

    cfg = TrainConfig(
        dataset=chunked,
        out=tmp_path / "full",
        model=ModelConfig(**SMALL),
        cache=tmp_path / "cache",
        steps=30,
        batch_size=4,
        lr=3e-3,
        warmup=5,
        save_every=10,
        val_episodes=1,
        val_every=10,
        threads=1,
        progress=False,
    )
    full = train(cfg)
    assert not (tmp_path / "full" / STATE_FILE).exists() and full["resumed_at_step"] == 0

    real, calls = train_mod.action_loss, [0]

    def dies_in_step_25(*args, **kwargs):
        calls[0] += 1
        if calls[0] == 25 + 2:  # + the two validations (after steps 10 and 20) that also compute the loss
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(train_mod, "action_loss", dies_in_step_25)
    cut = TrainConfig(**{**cfg.__dict__, "out": tmp_path / "cut"})
    with pytest.raises(KeyboardInterrupt):
        train(cut)
    assert torch.load(tmp_path / "cut" / STATE_FILE, weights_only=True)["step"] == 20
    assert not (tmp_path / "cut" / "model.safetensors").exists()  # nothing that looks like a finished policy
    monkeypatch.setattr(train_mod, "action_loss", real)
    with pytest.raises(
        ValueError, match=r"train_state\.pt: the saved state of another training run \(lr differ"
    ):
        train(TrainConfig(**{**cut.__dict__, "lr": 1e-3}))
    resumed = train(cut)
    assert resumed["resumed_at_step"] == 20 and not (tmp_path / "cut" / STATE_FILE).exists()
    assert (tmp_path / "cut" / "model.safetensors").read_bytes() == (
        tmp_path / "full" / "model.safetensors"
    ).read_bytes()
    logs = [json.loads((tmp_path / d / "train_log.json").read_text()) for d in ("full", "cut")]
    assert logs[0]["train"] == logs[1]["train"] and logs[0]["val"] == logs[1]["val"]
    # Done already: the same command again trains nothing and leaves the policy as it is.
    before = (tmp_path / "cut" / "model.safetensors").stat().st_mtime_ns
    again = train(cut)
    assert again["already_trained"] and again["final_loss"] == resumed["final_loss"]
    assert (tmp_path / "cut" / "model.safetensors").stat().st_mtime_ns == before
    # Another run's finished policy is never replaced (other lr; other steps), and is left intact.
    for other in ({"lr": 1e-3}, {"steps": 31}):
        with pytest.raises(ValueError, match=r"holds the policy of another training run .*differ"):
            train(TrainConfig(**{**cut.__dict__, **other}))
    assert (tmp_path / "cut" / "model.safetensors").stat().st_mtime_ns == before


@pytest.mark.slow
def test_closed_loop_episode_in_libero(chunked, tmp_path):
    """A trained checkpoint acts in the real environment: LIBERO's protocol runs and reports SR and CT; a
    killed
    evaluation resumes from its episode log to the same results; 2 worker processes give the same episodes;
    an out folder of another run is refused."""
    import av

    from vla4d_model.evaluate import EPISODES_FILE, TIMING_FIELDS, EvalConfig, evaluate
    from vla4d_model.train import TrainConfig, train

    train(
        TrainConfig(
            dataset=chunked,
            out=tmp_path / "pol",
            model=ModelConfig(**SMALL),
            cache=tmp_path / "cache",
            steps=5,
            batch_size=4,
            threads=1,
            progress=False,
        )
    )
    cfg = EvalConfig(
        checkpoint=tmp_path / "pol",
        suite="libero_spatial",
        tasks=(0,),
        episodes=2,
        max_steps=8,
        out=tmp_path / "eval",
        video=1,
        progress=False,
    )
    result = evaluate(cfg)
    ep, ep1 = result["episodes"]
    assert (ep["task"], ep["init_state"], ep1["init_state"]) == (0, 0, 1) and 1 <= ep["queries"] <= ep[
        "steps"
    ] <= 8
    if not ep["success"]:
        assert ep["steps"] == 8 and ep["completion_time_s"] is None
    (placed,) = ep["placements"]  # how far the bowl got (8 steps: not lifted, the summary says so)
    assert (placed["object"], placed["target"]) == ("akita_black_bowl_1", "plate_1")
    assert placed["rise_m"] < 0.03
    s = result["summary"]["overall"]
    assert s["episodes"] == 2 and s["success_rate"] in (0.0, 50.0, 100.0)
    assert s["failures"]["not_lifted"] == 2 - round(s["success_rate"] / 50)
    for e in (ep, ep1):  # where the time went: each part measured, together within the episode's wall time
        parts = [e["physics_s"], e["render_s"], e["inference_s"]]
        assert all(x > 0 for x in parts) and sum(parts) <= e["wall_s"] + 0.01
    if s["success_rate"] == 0.0:
        assert s["success_rate_ci95"] == [0.0, 84.2]  # Clopper-Pearson, 0 of 2
    out = tmp_path / "eval"
    assert "| all | 2 |" in (out / "results.md").read_text() and (out / "results.png").stat().st_size > 1000
    assert json.loads((out / "results.json").read_text())["summary"] == result["summary"]
    # One video (the first episode): a frame per control step plus the start, agentview | wrist side by side.
    (mp4,) = sorted((out / "videos").iterdir())
    assert mp4.name == f"task0_init0_{'success' if ep['success'] else 'failure'}.mp4"
    with av.open(str(mp4)) as c:
        frames = list(c.decode(video=0))
    assert len(frames) == ep["steps"] + 1 and (frames[0].width, frames[0].height) == (256, 144)
    # Killed while writing the second episode: the torn line is dropped and only that episode runs again.
    log = out / EPISODES_FILE
    first = log.read_text().splitlines()[0]
    log.write_text(first + "\n" + '{"task": 0, "init_st')
    again = evaluate(cfg)
    assert again["episodes"][0] == ep  # not rerun: even its wall time is the logged one
    assert {k: v for k, v in again["episodes"][1].items() if k not in TIMING_FIELDS} == {
        k: v for k, v in ep1.items() if k not in TIMING_FIELDS
    }  # rerun, deterministic
    assert again["summary"] == result["summary"] and len(log.read_text().splitlines()) == 2
    # Two worker processes (one episode each): the same episodes as one process.
    par = evaluate(EvalConfig(**{**cfg.__dict__, "out": tmp_path / "eval2", "video": 0, "workers": 2}))
    no_wall = lambda eps: [{k: v for k, v in e.items() if k not in TIMING_FIELDS} for e in eps]
    assert no_wall(par["episodes"]) == no_wall(result["episodes"]) and par["summary"] == result["summary"]
    # The same folder with another hold limit would mix two evaluations: refused, naming the file and key.
    with pytest.raises(ValueError, match=r"eval_run\.json: max_hold differ"):
        evaluate(EvalConfig(**{**cfg.__dict__, "max_hold": 3}))


@pytest.mark.slow
def test_an_episode_starts_from_the_same_scene_whatever_ran_before_it():
    """LIBERO's init states do not hold the fixtures (the cabinet, the stove): a reset places them at random.
    The evaluation seeds each episode's reset by its init state, so an episode sees the same scene in any
    process, after any other episodes (a resume, another worker count) and as lerobot-eval's (1000 + k)."""
    from vla4d_data import sim
    from vla4d_model.evaluate import EVAL_SEED, NOOP, SETTLE_STEPS, start_episode

    env = sim.LiberoSim(sim.get_task("libero_spatial", 0), sim.SimConfig(cameras=("agentview",), height=64,
                                                                          width=64))
    try:
        start_episode(env, 1)
        alone = env.render()["agentview"].rgb
        np.random.seed(7)
        start_episode(env, 0)
        start_episode(env, 1)
        assert np.array_equal(env.render()["agentview"].rgb, alone)
        env.reset()  # the same start unseeded (as before the fix): the fixtures land elsewhere
        env.set_init_state(1)
        env.forward()
        for _ in range(SETTLE_STEPS):
            env.step(NOOP)
        env.forward()
        assert not np.array_equal(env.render()["agentview"].rgb, alone)
        assert EVAL_SEED == 1000  # lerobot-eval's default --seed
    finally:
        env.close()


@pytest.mark.slow
def test_validation_episodes_start_from_held_out_layouts_made_as_the_demos_are():
    """`vla4d-model eval --layout-seed S`: episode k starts from the layout the demos' attempt k would have
    with base seed S (perturbed within the BDDL regions, settled, the model rebuilt from its XML), the same in
    any order, and not a benchmark init state."""
    from vla4d_data import sim
    from vla4d_model.evaluate import start_episode

    env = sim.LiberoSim(sim.get_task("libero_spatial", 0), sim.SimConfig(cameras=("agentview",), height=64,
                                                                          width=64))
    try:
        start_episode(env, 1, layout_seed=5)
        first, state = env.render()["agentview"].rgb, env.get_state()
        start_episode(env, 0, layout_seed=5)
        other = env.get_state()
        start_episode(env, 1, layout_seed=5)
        assert np.array_equal(env.get_state(), state) and np.array_equal(env.render()["agentview"].rgb, first)
        assert not np.allclose(other, state)
        start_episode(env, 1)  # the benchmark's init state 1
        assert not np.allclose(env.get_state()[1:], state[1:], atol=1e-3)
    finally:
        env.close()


@pytest.mark.slow
def test_episodes_record_how_far_the_goal_object_got_read_from_the_simulator():
    """Each episode records, per placement of the goal (libero_spatial: the bowl on the plate), how high the
    object rose above its start and how far its centre ended from the target's, horizontally; the summary
    sorts failures into not lifted / lifted / at target by it. Checked by moving the real bowl in the real
    scene: up 10 cm, then over the plate's centre."""
    from vla4d_data import sim
    from vla4d_model.evaluate import start_episode
    from vla4d_model.placements import AT_TARGET_M, PlacementTracker, failure_stage

    env = sim.LiberoSim(sim.get_task("libero_spatial", 0), sim.SimConfig(render=False))
    try:
        start_episode(env, 0)
        tracker = PlacementTracker(env)
        start = tracker.summary()
        assert [(p["object"], p["target"]) for p in start] == [("akita_black_bowl_1", "plate_1")]
        assert start[0]["rise_m"] == 0.0 and start[0]["end_xy_m"] > AT_TARGET_M
        assert failure_stage(start) == "not_lifted"
        bowl = env.object_bodies()["akita_black_bowl_1"]
        plate_xy = env.body_pose(env.object_bodies()["plate_1"])[0][:2]
        adr = 1 + int(env.model.jnt_qposadr[env.model.body_jntadr[env.body_id(bowl)]])  # its free joint
        state = env.get_state()
        state[adr + 2] += 0.10
        env.set_state(state)
        tracker.update()
        lifted = tracker.summary()[0]
        assert lifted["rise_m"] == pytest.approx(0.10, abs=1e-4)
        assert lifted["end_xy_m"] == start[0]["end_xy_m"]
        assert failure_stage([lifted]) == "lifted"
        state[adr : adr + 2] = plate_xy
        state[adr + 2] -= 0.05
        env.set_state(state)
        tracker.update()
        over = tracker.summary()[0]
        assert over["rise_m"] == pytest.approx(0.10, abs=1e-4)  # the highest it got, not where it is
        assert over["end_rise_m"] == pytest.approx(0.05, abs=1e-4)  # where it is: held 5 cm up
        assert start[0]["end_rise_m"] == 0.0 and lifted["end_rise_m"] == pytest.approx(0.10, abs=1e-4)
        assert over["end_xy_m"] < 0.01 and failure_stage([over]) == "at_target"
    finally:
        env.close()


def test_the_summary_sorts_failures_by_how_far_they_got():
    from vla4d_model.evaluate import Episode
    from vla4d_model.results import format_markdown, summarize

    def ep(task, success, rise=None, xy=None):
        placements = None if rise is None else [{"object": "b", "target": "p", "rise_m": rise,
                                                  "end_xy_m": xy}]
        return Episode(task, 0, success, 100 if success else 220, 5.0 if success else None, 10, 1.0,
                       placements=placements)

    eps = [ep(0, True, 0.1, 0.0), ep(0, False, 0.01, 0.2), ep(0, False, 0.1, 0.2), ep(1, False, 0.12, 0.04),
           ep(1, False, 0.12, 0.06)]
    s = summarize(eps)
    assert s["tasks"]["0"]["failures"] == {"not_lifted": 1, "lifted": 1, "at_target": 0}
    assert s["tasks"]["1"]["failures"] == {"not_lifted": 0, "lifted": 1, "at_target": 1}
    assert s["overall"]["failures"] == {"not_lifted": 1, "lifted": 2, "at_target": 1}
    md = format_markdown({"summary": s, "config": {"checkpoint": "c", "suite": "libero_spatial"}})
    assert "| all | 4 | 1 | 2 | 1 |" in md
    old = summarize([ep(0, False)])  # a log from before placements were recorded: no breakdown
    assert "failures" not in old["overall"]
    assert "not lifted" not in format_markdown({"summary": old, "config": {"checkpoint": "c", "suite": "s"}})


class _ProtocolEnv:
    """A stand-in for LiberoSim that records the calls of the evaluation loop and succeeds at a given step."""

    def __init__(self, succeed_at: int | None) -> None:
        self.succeed_at, self.calls, self.policy_steps, self.executed = succeed_at, [], 0, []

    def reset(self, seed=None):
        self.calls.append(f"reset {seed}")

    def set_init_state(self, i):
        self.calls.append(f"init {i}")

    def forward(self):
        pass

    def step(self, action):
        noop = np.array_equal(action, [0, 0, 0, 0, 0, 0, -1.0])
        self.calls.append("noop" if noop and self.policy_steps == 0 and "act" not in self.calls else "step")
        if self.calls[-1] == "step":
            self.policy_steps += 1
            self.executed.append(np.asarray(action))

    def check_success(self):
        return self.succeed_at is not None and self.policy_steps >= self.succeed_at

    def render(self):
        return {}

    def proprio(self):
        from types import SimpleNamespace

        return SimpleNamespace(state=lambda: np.zeros(9))

    def goal(self):  # no placement to follow (PlacementTracker records none)
        return []

    def object_bodies(self):
        return {}

    def fixture_bodies(self):
        return {}

    def site_names(self):
        return []


class _ProtocolPolicy:
    def __init__(self, env, dts, use_dt=True, horizon=1):
        from types import SimpleNamespace

        self.env, self.dts, self.cfg = env, list(dts), SimpleNamespace(history=1, use_dt=use_dt)
        self.horizon, self.calls = horizon, 0

    def reset(self):
        pass

    def observe(self, frames, t):
        pass

    def act(self, state, text):
        self.env.calls.append("act")
        self.calls += 1  # command k of call c: [c, k, 0, ...]: the loop's execution order is visible
        cmds = np.zeros((self.horizon, 7))
        cmds[:, 0], cmds[:, 1] = self.calls, np.arange(self.horizon)
        return cmds, self.dts.pop(0) if len(self.dts) > 1 else self.dts[0]


def test_the_evaluation_protocol_settles_holds_and_times_as_libero_does():
    """LIBERO's protocol, checked against literal numbers: 10 no-op settling steps before the first policy
    call; each command held round(dt * 20 Hz) steps, at least 1 and at most 20; success checked after every
    step (the episode stops there, completion time = steps / 20 Hz); without success, exactly the step
    limit."""
    from types import SimpleNamespace

    from vla4d_model.evaluate import run_episode

    task = SimpleNamespace(index=3, language="pick it up")
    env = _ProtocolEnv(succeed_at=37)
    policy = _ProtocolPolicy(env, dts=[0.5, 5.0, 0.0, 0.26])  # holds 10, 20 (not 100), 1, then 5 each
    ep = run_episode(env, policy, task, init=7, limit=220, max_hold=20)
    assert env.calls[:12] == ["reset 1007", "init 7"] + ["noop"] * 10 and env.calls[12] == "act"
    assert ep.success and ep.steps == 37 and ep.completion_time_s == 1.85 and ep.queries == 5  # 10+20+1+5+1
    assert (ep.task, ep.init_state) == (3, 7)
    env = _ProtocolEnv(succeed_at=None)
    ep = run_episode(env, _ProtocolPolicy(env, dts=[0.75]), task, init=0, limit=220, max_hold=20)
    assert not ep.success and ep.steps == 220 and ep.completion_time_s is None and ep.queries == 15  # 15 x 15
    env = _ProtocolEnv(succeed_at=None)
    ep = run_episode(env, _ProtocolPolicy(env, dts=[0.5], use_dt=False), task, init=0, limit=30, max_hold=20)
    assert ep.steps == 30 and ep.queries == 30  # without dt every command lasts one control step


def test_an_action_chunk_runs_its_commands_in_order_for_dt_at_most_the_chunk():
    from types import SimpleNamespace

    from vla4d_model.evaluate import plan_hold, run_episode

    task = SimpleNamespace(index=0, language="x")
    env = _ProtocolEnv(succeed_at=None)
    policy = _ProtocolPolicy(env, dts=[0.1, 5.0, 0.0], horizon=4)  # 2 steps, 4 (the chunk, not 20), 1 each
    ep = run_episode(env, policy, task, init=0, limit=10, max_hold=20)
    order = [(int(a[0]), int(a[1])) for a in env.executed]
    assert order == [(1, 0), (1, 1), (2, 0), (2, 1), (2, 2), (2, 3), (3, 0), (4, 0), (5, 0), (6, 0)]
    assert ep.steps == 10 and ep.queries == 6
    env = _ProtocolEnv(succeed_at=None)  # without dt: the whole chunk, then observe again
    run_episode(env, _ProtocolPolicy(env, dts=[0.0], use_dt=False, horizon=3), task, 0, limit=6, max_hold=20)
    assert [(int(a[0]), int(a[1])) for a in env.executed] == [(1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2)]
    assert (
        plan_hold(0.5, 1, 20, True) == 10
        and plan_hold(0.5, 8, 20, True) == 8
        and plan_hold(0.5, 8, 5, True) == 5
    )


def test_action_chunk_targets_are_the_next_commands_masked_past_the_episode_end(tmp_path):
    from vla4d_model.data import Samples, Vocab

    # A two-episode cache of 5 + 3 frames whose recorded commands count the rows.
    n = 8
    cache = tmp_path / "cache"
    cache.mkdir()
    action = np.zeros((n, 7), np.float32)
    action[:, 0], action[:, 6] = np.arange(n), np.where(np.arange(n) % 2, 1.0, -1.0)
    arrays = {
        "images": np.zeros((n, 1, 3, 16, 16), np.uint8),
        "points": np.zeros((n, 1, 1, 3), np.float32),
        "state": np.zeros((n, 9), np.float32),
        "timestamp": np.zeros(n, np.float32),
        "episode": np.array([0] * 5 + [1] * 3),
        "task": np.zeros(n, np.int64),
        "action": action,
        "command": action,
        "time_left": np.full(n, 0.2, np.float32),
        "chunk_dt": np.full(n, 0.4, np.float32),
    }
    for k, v in arrays.items():
        np.save(cache / f"{k}.npy", v)
    (cache / "meta.json").write_text(json.dumps({"tasks": ["x"], "task_indices": [0]}))
    cfg = ModelConfig(cameras=("agentview",), image_size=16, patch=16, action_horizon=3)
    norm = Normalizer((0.0,) * 6, (1.0,) * 6, 0.1)
    data = Samples(cache, cfg, Vocab(("x",)), norm)
    item = data[3]  # rows 3, 4 of episode 0, then padding (row 4 repeated, masked)
    seq = item["target"][:-1].reshape(3, 7)
    assert seq[:, 0].tolist() == [3.0, 4.0, 4.0] and item["mask"].tolist() == [1.0, 1.0, 0.0]
    assert seq[:, 6].tolist() == [1.0, -1.0, -1.0] and float(item["target"][-1]) == pytest.approx(2.0)
    assert data[5]["target"][:-1].reshape(3, 7)[:, 0].tolist() == [5.0, 6.0, 7.0]  # episode 1: its own rows
    # The loss leaves the padded step out: a wrong prediction there costs nothing.
    pred = item["target"].clone()[None]
    pred[0, 14] += 5.0  # step 2's dx
    assert float(action_loss(pred, item["target"][None], mask=item["mask"][None])["total"]) == 0.0
    assert float(action_loss(pred, item["target"][None])["total"]) > 0.0
    assert VLA4D(cfg, 3).head[-1].out_features == 3 * 7 + 1


@pytest.mark.slow
def test_grid_trains_evaluates_skips_what_is_done_and_builds_the_tables(chunked, tmp_path):
    import shutil

    from vla4d_model import grid

    small = {"width": 32, "heads": 2, "layers": 1, "fourier_dim": 16}
    spec_file = tmp_path / "grid.json"
    spec_file.write_text(
        json.dumps(
            {
                "suite": "libero_spatial",
                "dataset": str(chunked),
                "train": {
                    "steps": 3,
                    "batch_size": 2,
                    "warmup": 1,
                    "threads": 1,
                    "progress": False,
                    "cache": str(tmp_path / "cache"),
                },
                "eval": {"episodes": 1, "max_steps": 2, "tasks": [0], "progress": False},
                "rows": {"full": {"model": small}, "no4d": {"model": {**small, "fusion": "none"}}},
                "tables": {"4D cues": ["full", "no4d"]},
                "store": str(tmp_path / "store"),
                "store_weights": ["full"],
            }
        )
    )
    spec = grid.load(spec_file)
    first = grid.run(spec, tmp_path / "g")
    assert set(first) == {"full", "no4d"} and all(r["train_wall_s"] is not None for r in first.values())
    again = grid.run(spec, tmp_path / "g")  # nothing left to do: the costs measured the first time stay
    assert [r["train_wall_s"] for r in again.values()] == [r["train_wall_s"] for r in first.values()]
    # each finished row went to the store (weights only for the main rows named), and a new machine's empty
    # out folder gets both rows back from it, with the costs measured when they ran
    assert (tmp_path / "store" / "full" / "model.safetensors").is_file()
    assert not (tmp_path / "store" / "no4d" / "model.safetensors").exists()
    fresh = grid.run(spec, tmp_path / "g_new")
    assert fresh == again
    # a session stopped during no4d's evaluation (no row record; the episode log as committed) and a new
    # machine (no out folder): no4d's weights are not stored, so the same command trains it again, to the
    # same bytes, and its evaluation resumes from the stored episodes (other bytes would be refused there)
    (tmp_path / "store" / "no4d" / "row.json").unlink()
    shutil.rmtree(tmp_path / "g")
    resumed = grid.run(spec, tmp_path / "g", rows=["no4d"])["no4d"]
    assert resumed["checkpoint_sha256"] == again["no4d"]["checkpoint_sha256"]
    assert resumed["eval_wall_s"] == again["no4d"]["eval_wall_s"]  # the stored episode, not a new one
    dest = grid.tables(spec, tmp_path / "g", tmp_path / "tables")
    table = json.loads((dest / "tables.json").read_text())["tables"]["4D cues"]
    assert [r["row"] for r in table["runs"]] == ["full", "no4d"] and table["paired"][0][
        "paired_episodes"
    ] == 1
    assert "## 4D cues" in (dest / "tables.md").read_text()
    spec_file.write_text(
        json.dumps({**json.loads(spec_file.read_text()), "rows": {"x": {"model": {"fuse": 1}}}})
    )
    with pytest.raises(grid.GridError, match=r"rows\.x\.model: unknown field\(s\) fuse"):
        grid.load(spec_file)


def test_make_baseline_and_ablation_train_the_grids_full_and_no4d_rows(tmp_path, monkeypatch):
    """`make baseline` / `make ablation` write data/grid_<suite>/{full,no4d} with the options the grid file
    gives those rows, so `make grid` finds them trained (a policy trained with other options is refused, not
    reused) and their evaluations count as the grid's."""
    import shlex
    from dataclasses import asdict
    from pathlib import Path

    from typer.testing import CliRunner

    from vla4d_model import cli, grid
    from vla4d_model import train as train_mod

    seen, done = [], {"first_loss": 0, "final_loss": 0}
    monkeypatch.setattr(train_mod, "train", lambda cfg: seen.append(cfg) or done)
    base = shlex.split(make_util.make_value("BASELINE_TRAIN"))
    for extra in ([], shlex.split(make_util.make_value("ABLATION"))):
        args = ["train", "data/vla4d_libero_spatial_64nr_chunked", "--out", "x", *base, *extra]
        res = CliRunner().invoke(cli.app, args)
        assert res.exit_code == 0, res.output
    spec = grid.load(Path(__file__).parents[1] / "benchmarks" / "grids" / "libero_spatial.json")
    assert Path(spec["dataset"]) == Path("data/vla4d_libero_spatial_64nr_chunked")
    assert make_util.make_value("BASE_DATA", SUITE="libero_spatial") + "_chunked" == spec["dataset"]
    # fewer demos per task render into their own folder, never into the 50-demo dataset the grid reads
    d20 = make_util.make_value("BASE_DATA", SUITE="libero_spatial", BASE_DEMOS="20")
    assert d20 == "data/vla4d_libero_spatial_64nr_d20"
    # ... from the same work folder, whose shards the 50-demo build reuses
    work = make_util.make_value("BASE_WORK", SUITE="libero_spatial")
    assert make_util.make_value("BASE_WORK", SUITE="libero_spatial", BASE_DEMOS="20") == work
    assert make_util.make_value("BASE_POLICY", SUITE="libero_spatial") == "data/grid_libero_spatial/full"
    assert make_util.make_value("ABL_POLICY", SUITE="libero_goal") == "data/grid_libero_goal/no4d"
    for cfg, row in zip(seen, ("full", "no4d"), strict=True):
        want, _ = grid.row_configs(spec, row, tmp_path)

        def trajectory(c):
            return {k: v for k, v in asdict(c).items() if k not in ("out", "progress", "dataset")}

        assert trajectory(cfg) == trajectory(want), row
    ev = shlex.split(make_util.make_value("BASELINE_EVAL"))
    assert ev[ev.index("--episodes") + 1] == str(spec["eval"]["episodes"]) == "50"


def _provenance_of(cfg) -> dict:
    """policy.json's provenance parts that train_command reads, as train() writes them."""
    from dataclasses import asdict
    from pathlib import Path

    plain = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items() if k != "model"}
    return json.loads(json.dumps({"train_config": plain, "train_key": {"model": cfg.model.to_dict()}}))


def test_published_commands_name_the_dataset_the_checkpoint_was_trained_on():
    """`vla4d-model publish` rebuilds the train command on the checkpoint's recorded dataset (the model's own
    64 px render is not `make render`'s 128 px one) and says which make command builds it."""
    from vla4d_model.publish import data_command, dataset_path

    prov = {"dataset": "data/vla4d_libero_spatial_64nr_chunked"}
    assert dataset_path(prov, "libero_spatial") == "data/vla4d_libero_spatial_64nr_chunked"
    assert dataset_path({"dataset": "/tmp/x/vla4d_libero_goal_64nr_d20_chunked"}, "libero_goal") == \
        "data/vla4d_libero_goal_64nr_d20_chunked"
    assert dataset_path({}, "libero_10") == "data/vla4d_libero_10_chunked"
    assert data_command("data/vla4d_libero_spatial_64nr_chunked", "libero_spatial") == \
        "make baseline-data SUITE=libero_spatial"
    assert data_command("data/vla4d_libero_goal_64nr_d20_chunked", "libero_goal") == \
        "make baseline-data SUITE=libero_goal BASE_DEMOS=20"
    assert data_command("data/vla4d_libero_10_chunked", "libero_10").startswith("# ")
    d20 = make_util.make_value("BASE_DATA", SUITE="libero_goal", BASE_DEMOS="20")
    assert d20 == "data/vla4d_libero_goal_64nr_d20"
    assert data_command("data/vla4d_libero_spatial_64nr_w1.75_chunked", "libero_spatial") == \
        "make baseline-data SUITE=libero_spatial BASE_LAYOUT_SCALE=1.75"
    wide = make_util.make_value("BASE_DATA", SUITE="libero_spatial", BASE_LAYOUT_SCALE="1.75")
    assert wide == "data/vla4d_libero_spatial_64nr_w1.75"
    assert data_command("data/vla4d_libero_spatial_64nr_n0.2_chunked", "libero_spatial") == \
        "make baseline-data SUITE=libero_spatial BASE_ACTION_NOISE=0.2"
    noisy = make_util.make_value("BASE_DATA", SUITE="libero_spatial", BASE_ACTION_NOISE="0.2")
    assert noisy == "data/vla4d_libero_spatial_64nr_n0.2"
    assert make_util.make_value("BASE_DEMOS_DIR", BASE_ACTION_NOISE="0.2").endswith("demos_n0.2")
    set_down = make_util.make_value("BASE_DATA", SUITE="libero_spatial", BASE_PLACE_DROP="0")
    assert set_down == "data/vla4d_libero_spatial_64nr_p0"
    assert make_util.make_value("BASE_DEMOS_DIR", BASE_PLACE_DROP="0") == "data/demos_p0"
    assert (
        data_command(set_down + "_chunked", "libero_spatial")
        == "make baseline-data SUITE=libero_spatial BASE_PLACE_DROP=0"
    )
    assert make_util.make_value("BASE_DEMOS_DIR", BASE_LAYOUT_SCALE="1.75") == "data/demos_w1.75"
    assert make_util.make_value("BASE_DEMOS_DIR") == "data/demos"


def test_the_published_train_command_trains_the_same_run(monkeypatch):
    """The command `vla4d-model publish` writes for a checkpoint, run again, configures the same training
    (every option that changes the weights), including non-default model switches; a setting the command
    cannot express is refused rather than silently dropped."""
    from dataclasses import asdict, replace

    from typer.testing import CliRunner

    from vla4d_model import cli
    from vla4d_model import train as train_mod
    from vla4d_model.train import TrainConfig

    seen, done = [], {"first_loss": 0, "final_loss": 0}
    monkeypatch.setattr(train_mod, "train", lambda cfg: seen.append(cfg) or done)
    model = ModelConfig(fusion="none", temporal=False, history=3, use_dt=False, point_pool="clip_mean")
    want = TrainConfig(dataset="d", out="o", model=model, steps=20000, val_episodes=10, val_pick="spread",
                       threads=1, augment_shift=0, seed=1)
    argv = cli.train_command(_provenance_of(want), "d", "o")
    assert argv[:5] == ["vla4d-model", "train", "d", "--out", "o"] and "--no-temporal" in argv
    res = CliRunner().invoke(cli.app, argv[1:])
    assert res.exit_code == 0, res.output
    assert asdict(seen[0]) == asdict(want)
    assert cli.train_command(_provenance_of(TrainConfig(dataset="d", out="o")), "d", "o")[5:] == []
    with pytest.raises(ValueError, match=r"train_config\.weight_decay = 0\.1: vla4d-model train has no"):
        cli.train_command(_provenance_of(replace(want, weight_decay=0.1)), "d", "o")
    with pytest.raises(ValueError, match=r"model\.heads = 8"):
        cli.train_command(_provenance_of(replace(want, model=replace(model, heads=8))), "d", "o")


@pytest.mark.slow
def test_publish_copies_a_checkpoint_with_its_own_complete_evaluation_only(chunked, tmp_path):
    """`vla4d-model publish` writes the checkpoint + model card and the evaluation + training log + commands;
    it says when the evaluation is not LIBERO's standard protocol, and refuses an evaluation of another
    checkpoint or one that was cut short."""
    from pathlib import Path

    from vla4d_model.cli import train_command
    from vla4d_model.evaluate import EvalConfig, evaluate
    from vla4d_model.policy import Policy
    from vla4d_model.publish import PublishError, publish
    from vla4d_model.train import TrainConfig, train

    small = ModelConfig(**SMALL)
    for out, seed in (("a", 0), ("b", 1)):
        train(TrainConfig(dataset=chunked, out=tmp_path / out, model=small, steps=2, batch_size=2, threads=1,
                          progress=False, seed=seed, cache=tmp_path / "cache"))
    evaluate(EvalConfig(checkpoint=tmp_path / "a", suite="libero_spatial", tasks=(0,), episodes=1,
                        max_steps=2, out=tmp_path / "a_eval", progress=False))
    facts = publish(tmp_path / "a", tmp_path / "a_eval", tmp_path / "models" / "m", tmp_path / "res" / "m",
                    "m", train_command)
    assert not facts["protocol"]["standard"] and facts["protocol"]["episodes_per_task"] == 1
    assert Policy.load(tmp_path / "models" / "m").cfg == small  # the copy loads as the checkpoint it is
    card = (tmp_path / "models" / "m" / "README.md").read_text()
    assert "not the standard protocol" in card and facts["eval_command"] in card
    for f in ("results.json", "episodes.jsonl", "eval_run.json", "train_log.json", "loss.png", "commands.md"):
        assert (tmp_path / "res" / "m" / f).is_file(), f
    # SMALL's sizes (heads, fourier_dim) have no train option: said, not dropped from the command
    cmd = facts["train_command"]
    assert cmd.startswith("# not expressible") and "model.heads = 2" in cmd
    assert "NOT the standard protocol" in (tmp_path / "res" / "m" / "commands.md").read_text()
    # the rebuilt command trains on the recorded dataset (its folder name under data/), not a guessed one
    assert facts["data_command"].startswith(f"# data/{Path(chunked).name}: ")
    with pytest.raises(PublishError, match=r"a_eval/eval_run\.json: evaluates another checkpoint"):
        publish(tmp_path / "b", tmp_path / "a_eval", tmp_path / "x", tmp_path / "y", "b", train_command)
    (tmp_path / "a_eval" / "results.json").unlink()  # as a killed evaluation leaves it
    with pytest.raises(PublishError, match=r"results\.json: missing"):
        publish(tmp_path / "a", tmp_path / "a_eval", tmp_path / "x", tmp_path / "y", "a", train_command)


def test_grid_plan_estimates_what_is_left_from_the_rows_measured(tmp_path):
    """`make grid GRID_ARGS=--plan` before and during the grid: rows not run yet get CPU-hour estimates scaled
    from the measured rows (training by samples, evaluation by episodes), and the total left is summed."""
    from pathlib import Path

    from vla4d_model import grid

    spec = grid.load(Path(__file__).parents[1] / "benchmarks" / "grids" / "libero_spatial.json")
    spec.pop("store")  # the committed store's rows count as done: here only what runs in tmp_path
    assert spec["train"]["threads"] == 2  # training CPU-hours: wall x 2
    before = grid.plan(spec, tmp_path)
    assert not any(r.get("done") for r in before[:-1]) and before[-1] == {"row": "total", "left_cpu_h": None}
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "row.json").write_text(
        json.dumps({"row": "full", "train_wall_s": 7200.0, "eval_wall_s": 18000.0, "episodes": 500})
    )
    rows = {r["row"]: r for r in grid.plan(spec, tmp_path)}
    assert rows["full"]["done"] and rows["full"]["train_wall_s"] == 7200.0
    assert rows["no4d"]["estimate_train_cpu_h"] == 4.0 and rows["no4d"]["estimate_eval_cpu_h"] == 5.0
    assert rows["fusion_concat"]["estimate_eval_cpu_h"] == 2.0  # 20 init states per task: 200 episodes
    per_task = [r.get("eval", {}).get("episodes", 50) for n, r in spec["rows"].items() if n != "full"]
    n50, n20 = per_task.count(50), per_task.count(20)
    assert rows["total"]["left_cpu_h"] == round(n50 * 9.0 + n20 * 6.0, 1)


def test_policy_records_a_reflection_off_render_so_evaluation_renders_the_same(tmp_path):
    """A dataset rendered with `--no-reflection` (the ~2x faster renderer, no mirror image on the stove) must
    give a policy that evaluation renders without reflections too: the setting comes from the episodes'
    recorded render config; a dataset without sidecars is taken as LIBERO's look (on)."""
    from vla4d_data import schema as C
    from vla4d_data.render.lerobot_io import write_sidecar
    from vla4d_model.evaluate import Runner
    from vla4d_model.policy import Policy
    from vla4d_model.train import render_reflection

    assert render_reflection(tmp_path / "none") is True
    write_sidecar(tmp_path / "ds", 0, {C.EP_RENDER_CONFIG: {"reflection": False}}, np.zeros(3), "<mujoco/>")
    assert render_reflection(tmp_path / "ds") is False
    pol = Policy(ModelConfig(**SMALL), Vocab(("a",)), Normalizer((0.0,) * 6, (1.0,) * 6, 0.1))
    pol.provenance = {"observation_size": [64, 64], "render_reflection": False}
    pol.save(tmp_path / "p")
    runner = Runner(tmp_path / "p", "libero_spatial", max_steps=None, max_hold=5)
    assert runner.size == [64, 64] and runner.reflection is False


def test_a_grid_row_found_in_its_committed_store_is_restored_not_rerun(tmp_path, monkeypatch):
    """A grid outlives its machine through its store: the published model and its 500 episodes, adopted as
    the `full` row, are restored into a fresh out folder without training or evaluating (no dataset needed);
    a grid file that changes the row's training or asks for more episodes is not answered from the store."""
    import shutil
    from pathlib import Path

    from vla4d_model import grid

    root = Path(__file__).parents[1]
    spec_file = tmp_path / "grid.json"
    committed = json.loads((root / "benchmarks" / "grids" / "libero_spatial.json").read_text())
    spec_file.write_text(json.dumps({**committed, "store": str(tmp_path / "store")}))
    spec = grid.load(spec_file)
    record = grid.adopt(spec, "full", root / "models" / "vla4d_libero_spatial",
                        root / "benchmarks" / "results" / "policy" / "libero_spatial")
    assert record["episodes"] == 500 and record["success_rate"] == 77.6
    # the committed store holds the same row
    stored = json.loads((root / committed["store"] / "full" / "row.json").read_text())
    assert stored["checkpoint_sha256"] == record["checkpoint_sha256"]

    def must_not_run(cfg):
        raise AssertionError(f"ran {cfg}")

    monkeypatch.setattr(grid, "train", must_not_run)
    monkeypatch.setattr(grid, "evaluate", must_not_run)
    done = grid.run(spec, tmp_path / "g", rows=["full"])
    assert done["full"]["success_rate"] == 77.6
    assert (tmp_path / "g" / "full" / "model.safetensors").is_file()
    assert (tmp_path / "g" / "full" / "eval" / "episodes.jsonl").is_file()
    plan = {r["row"]: r for r in grid.plan(spec, tmp_path / "fresh")}
    assert plan["full"]["done"] and not plan["no4d"]["done"]
    # other training options for the row: refused with the key that differs, not reused
    changed = {**json.loads(spec_file.read_text()), "train": {**committed["train"], "steps": 100}}
    spec_file.write_text(json.dumps(changed))
    with pytest.raises(grid.GridError, match="steps"):
        grid.run(grid.load(spec_file), tmp_path / "g2", rows=["full"])
    # more init states than stored: its weights are stored, so the row is not retrained (no dataset needed)
    # and its evaluation resumes in the store, from the 500 episodes there
    spec_file.write_text(json.dumps({**changed, "train": committed["train"],
                                     "eval": {**committed["eval"], "episodes": 60}}))
    with pytest.raises(AssertionError, match=r"ran EvalConfig\(checkpoint=.*g3/full.*store/full/eval"):
        grid.run(grid.load(spec_file), tmp_path / "g3", rows=["full"])
    assert (tmp_path / "g3" / "full" / "model.safetensors").is_file()
    assert not (tmp_path / "store" / "full" / "row.json").exists()  # no longer complete
    shutil.rmtree(tmp_path / "store")
