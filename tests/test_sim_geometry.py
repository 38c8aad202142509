"""Camera geometry and rendering, checked against the simulator itself in upright images."""

from __future__ import annotations

import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from vla4d_data import sim

pytestmark = pytest.mark.slow

# (suite, task, height, width): a table scene, a floor scene, and non-square images of both.
SCENES = {
    "table128": ("libero_spatial", 0, 128, 128),
    "floor128": ("libero_object", 0, 128, 128),
    "table96x160": ("libero_spatial", 0, 96, 160),
    "floor256x192": ("libero_object", 0, 256, 192),
}


@pytest.fixture(scope="module", params=list(SCENES))
def scene(request):
    suite, task, h, w = SCENES[request.param]
    env = sim.LiberoSim(sim.get_task(suite, task), sim.SimConfig(height=h, width=w))
    env.set_init_state(0)
    yield env
    env.close()


def _surface(env: sim.LiberoSim) -> tuple[np.ndarray, float]:
    """Body id and world height of the scene's support surface, read from the model."""
    m, d = env.model, env.data
    if "table_visual" in [m.geom(i).name for i in range(m.ngeom)]:
        g = m.geom("table_visual").id  # a box: its top face is at centre z + half height
        return m.geom_bodyid[g], float(d.geom_xpos[g][2] + m.geom_size[g][2])
    g = m.geom("floor").id  # a plane
    return m.geom_bodyid[g], float(d.geom_xpos[g][2])


@pytest.mark.parametrize("camera", ["agentview", "wrist"])
def test_object_origins_project_into_their_masks(scene, camera):
    frame = scene.render([camera])[camera]
    h, w = frame.rgb.shape[:2]
    seg = scene.segmentation(camera)
    root = np.where(seg >= 0, scene.model.body_rootid[np.maximum(seg, 0)], -1)
    checked = []
    for name, body in scene.object_bodies().items():
        mask = root == scene.model.body_rootid[scene.body_id(body)]
        pos, _ = scene.body_pose(body)
        u, v = sim.project(pos[None], frame.K, frame.T_world_cam)[0]
        if mask.sum() < 20 or not (0 <= u < w and 0 <= v < h):
            continue  # object (origin) not in view
        near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        assert near[int(v), int(u)], (
            f"{camera}: {name} origin projects to ({u:.1f}, {v:.1f}), outside its mask"
        )
        checked.append(name)
    assert len(checked) >= (3 if camera == "agentview" else 1), checked


@pytest.mark.parametrize("camera", ["agentview", "wrist"])
def test_surface_depth_backprojects_to_its_height(scene, camera):
    frame = scene.render([camera])[camera]
    body, z_true = _surface(scene)
    mask = cv2.erode((scene.segmentation(camera) == body).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(
        bool
    )
    pts = sim.backproject(frame.depth, frame.K, frame.T_world_cam)[mask]
    if scene.task.suite == "libero_spatial":  # keep the table's top face, not its front edge
        pts = pts[(np.abs(pts[:, 0]) < 0.48) & (np.abs(pts[:, 1]) < 0.58)]
    assert len(pts) > 500
    err = np.abs(pts[:, 2] - z_true)
    assert np.percentile(err, 95) < 0.005, f"p95 {np.percentile(err, 95) * 1000:.2f} mm"
    centre = sim.backproject(frame.depth, frame.K, frame.T_world_cam, offset=(0.5, 0.5))[mask]
    # The MSAA sample offset is what makes the depth exact; pixel centres are measurably off on agentview.
    assert np.median(err) <= np.median(np.abs(centre[:, 2] - z_true)) + 1e-6


def test_intrinsics_follow_image_size(scene):
    h, w = scene.config.height, scene.config.width
    K = scene.intrinsics("agentview")
    fovy = np.deg2rad(scene.model.cam_fovy[scene.model.camera("agentview").id])
    np.testing.assert_allclose(
        K, [[0.5 * h / np.tan(fovy / 2), 0, w / 2], [0, 0.5 * h / np.tan(fovy / 2), h / 2], [0, 0, 1]]
    )
    R = scene.extrinsics("wrist")[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_rendering_is_deterministic_and_not_blank(scene):
    first = scene.render()
    state = scene.get_state()
    scene.step(np.array([0.5, 0, 0, 0, 0, 0, -1.0]))  # move away, come back
    scene.set_state(state)
    again = scene.render()
    for cam in first:
        a, b = first[cam], again[cam]
        assert a.rgb.shape == (scene.config.height, scene.config.width, 3)
        assert a.rgb.tobytes() == b.rgb.tobytes(), cam
        assert a.depth.tobytes() == b.depth.tobytes(), cam
        assert a.rgb.std() > 10 and len(np.unique(a.rgb.reshape(-1, 3), axis=0)) > 100, f"{cam} looks blank"
        assert 0.01 < a.depth.min() < a.depth.max() < 10
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)


def test_images_are_upright(scene):
    """The floor/table is at the bottom of agentview: depth grows from the bottom row to the top row."""
    depth = scene.render(["agentview"])["agentview"].depth
    assert np.median(depth[-5:]) < np.median(depth[:5])


def test_missing_gl_gives_an_error_naming_the_packages():
    env = {k: v for k, v in os.environ.items() if k not in ("VLA4D_GL_OK", "DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glx"  # no X server here: a real GL failure
    code = (
        "from vla4d_data import sim\ntry:\n    sim.select_gl_backend()\nexcept sim.SimError as e:\n"
        "    print(e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120, check=False
    )
    assert "no headless OpenGL backend works" in out.stdout, out.stdout + out.stderr
    assert "libegl1" in out.stdout and "libosmesa6" in out.stdout
