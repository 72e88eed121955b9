"""The one mapping between the harness and LeRobot (bench/lerobot/features.py), without LeRobot:
what a served LeRobot policy receives from one of our observations, and what its actions become.
The served route end to end (a trained policy behind the websocket) is in
tests/test_lerobot_env.py, in LeRobot's environment."""

from __future__ import annotations

import numpy as np
import pytest

from bench.lerobot import features as F
from bench.policies.remote import IMAGE_KEYS, STATE_KEY
from bench.policies.server import observation_from_message


def _images(h: int = 6, w: int = 5) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    return {c: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for c in F.CAMERAS}


def test_wire_observation_becomes_a_lerobot_batch_of_one() -> None:
    images, proprio = _images(), np.arange(18, dtype=np.float32)
    message = {IMAGE_KEYS[c]: images[c] for c in F.CAMERAS}  # what the client sends
    message.update({STATE_KEY: proprio, "prompt": "push the blue cube"})
    obs = observation_from_message(message, F.CAMERAS)  # what the server makes of it
    batch = F.lerobot_observation(obs.images, obs.proprio, obs.instruction)
    assert set(batch) == {
        "observation.images.third_person",
        "observation.images.wrist",
        "observation.state",
        "task",
    }
    for camera in F.CAMERAS:
        image = batch[F.image_key(camera)]
        assert image.shape == (1, 3, 6, 5) and image.dtype == np.float32
        # channel c of pixel (y, x) is the HWC pixel's, scaled to [0, 1] as LeRobot's loader does
        np.testing.assert_array_equal(image[0], images[camera].transpose(2, 0, 1) / np.float32(255))
        assert image[0, 2, 4, 1] == np.float32(images[camera][4, 1, 2]) / 255
    np.testing.assert_array_equal(batch[F.STATE], proprio[None])  # raw: the policy normalises
    assert batch[F.TASK] == ["push the blue cube"]


def test_only_the_policys_cameras_and_clear_errors() -> None:
    batch = F.lerobot_observation(_images(), np.zeros(18), "x", cameras=("wrist",))
    assert F.image_key("third_person") not in batch and F.image_key("wrist") in batch
    with pytest.raises(KeyError, match="lacks cameras"):
        F.lerobot_observation({"wrist": _images()["wrist"]}, np.zeros(18), "x")
    with pytest.raises(ValueError, match="expected uint8"):
        F.chw_float(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="expected 18 values"):
        F.lerobot_observation(_images(), np.zeros(15), "x")


def test_actions_become_our_chunks() -> None:
    step = np.array([[0.5, -2.0, 0.1, 1.0]], np.float32)  # select_action: [1, 4]
    np.testing.assert_array_equal(
        F.action_chunk(step), np.float32([[0.5, -1.0, 0.1, 1.0]])
    )  # clipped
    assert F.action_chunk(step[0]).shape == (1, 4)
    chunk = np.linspace(-0.5, 0.5, 32 * 4, dtype=np.float32).reshape(1, 32, 4)
    np.testing.assert_array_equal(F.action_chunk(chunk, horizon=8), chunk[0, :8])
    assert F.action_chunk(chunk).shape == (32, 4)
    with pytest.raises(ValueError, match=r"expected actions \[n, 4\]"):
        F.action_chunk(np.zeros((1, 8, 7)))
    with pytest.raises(ValueError, match="batch of one"):
        F.action_chunk(np.zeros((2, 8, 4)))
    with pytest.raises(ValueError, match="not all finite"):
        F.action_chunk(np.full((1, 4), np.nan))
    with pytest.raises(ValueError, match="horizon"):
        F.action_chunk(chunk, horizon=0)


def test_names_match_the_harness() -> None:
    from bench.core.vocabulary import PROPRIO_DIM, VIEWS

    assert F.CAMERAS == VIEWS and len(F.STATE_NAMES) == PROPRIO_DIM
    assert F.camera_of("observation.images.wrist") == "wrist" and F.camera_of("action") is None
