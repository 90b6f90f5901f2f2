"""The mirror window's camera follows the chair (a rendered scene update, no window needed)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from g1runtime.sim.camera import ChaseCamera, track_chair
from g1runtime.sim.model import SceneIndex, build_model


def test_the_camera_keeps_the_chair_in_view_when_it_rolls_away():
    model = build_model(with_keyframes=False)
    data = mujoco.MjData(model)
    index = SceneIndex.from_model(model)
    mujoco.mj_forward(model, data)
    cam, opt, pert = mujoco.MjvCamera(), mujoco.MjvOption(), mujoco.MjvPerturb()
    scene = mujoco.MjvScene(model, maxgeom=4000)
    body = track_chair(cam, model, ChaseCamera(distance_m=2.5))
    assert body == index.chair_base_body and cam.distance == 2.5
    mujoco.mjv_updateScene(model, data, opt, pert, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
    start = cam.lookat.copy()
    np.testing.assert_allclose(start, data.subtree_com[body])
    # Roll robot and chair 3 m forward and 1 m left, as a long drive would.
    for qpos in (index.chair_qpos, index.robot_qpos):
        data.qpos[qpos.start : qpos.start + 2] += [3.0, 1.0]
    mujoco.mj_forward(model, data)
    mujoco.mjv_updateScene(model, data, opt, pert, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
    np.testing.assert_allclose(cam.lookat - start, [3.0, 1.0, 0.0], atol=1e-9)
    # The eye moved with it: the chair is still `distance` in front of the camera.
    eye = np.array(scene.camera[0].pos) + np.array(scene.camera[1].pos)
    assert np.linalg.norm(eye / 2 - cam.lookat) == pytest.approx(2.5, rel=0.05)


def test_a_bad_camera_distance_is_refused():
    with pytest.raises(ValueError, match=r"distance_m=0; expected > 0"):
        ChaseCamera(distance_m=0)
