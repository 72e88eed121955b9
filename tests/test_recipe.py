"""The parts that made the policies see: x0-parameterised flow, random shift, the conv stem, the
conv BC baseline and its blind control, and the switches that select them."""

from __future__ import annotations

import pytest
import torch

from bench.training.augment import random_shift
from bench.training.trainer import resolve_config
from models import flow
from models.config import ModelConfigError, PolicyConfig
from models.registry import build_policy
from models.stem import ConvStem


def test_x0_network_that_is_exact_makes_the_sampler_land_on_the_sample() -> None:
    x0 = torch.randn(3, 8, 4)
    noise = torch.randn(3, 8, 4)
    out = flow.euler_sample(
        lambda x, t: flow.to_velocity(x0, x, t, "x0"), noise, steps=10, shift=5.0
    )
    torch.testing.assert_close(out, x0)
    t = torch.full((3,), 0.7)
    x_t = flow.noisy_sample(x0, noise, t)
    torch.testing.assert_close(
        flow.to_velocity(x0, x_t, t, "x0"), flow.velocity_target(x0, noise), atol=1e-5, rtol=1e-5
    )
    assert flow.training_target(x0, noise, "x0") is x0


def test_random_shift_moves_each_view_once_for_all_frames() -> None:
    frames = torch.zeros(2, 9, 2, 16, 16, 3, dtype=torch.uint8)
    frames[:, :, :, 8, 8] = 255  # one bright pixel in every frame of every view
    out = random_shift(frames, pad=3, generator=torch.Generator().manual_seed(0))
    assert out.shape == frames.shape and out.dtype == torch.uint8
    for i in range(2):
        for v in range(2):
            where = {
                tuple(torch.nonzero(out[i, s, v, ..., 0]).flatten().tolist()) for s in range(9)
            }
            assert len(where) == 1  # the same shift at every time step
            (r, c) = next(iter(where))
            assert abs(r - 8) <= 3 and abs(c - 8) <= 3
    assert torch.equal(random_shift(frames, 0, torch.Generator()), frames)


def test_conv_stem_keeps_the_latent_grid_order() -> None:
    torch.manual_seed(0)
    stem = ConvStem(width=16, image_side=32, channels=8).eval()
    base = torch.zeros(1, 2, 32, 32, 3)
    poked = base.clone()
    poked[0, 1, 28:, 28:] = 1.0  # bottom-right patch of the wrist view
    diff = (stem(poked) - stem(base)).abs().sum(-1)[0]
    assert diff.shape == (128,)
    grid = diff.view(8, 16)
    assert torch.all(grid[:, :8] == 0)  # the third-person view's tokens do not see the wrist
    assert int(diff.argmax()) in (110, 111, 126, 127)  # the wrist view's bottom-right corner
    with pytest.raises(ValueError, match="built for 32 px"):
        stem(torch.zeros(1, 2, 64, 64, 3))


def test_architecture_switches_are_validated_naming_the_field() -> None:
    cases = [
        ({"architecture": "mlp"}, "architecture"),
        ({"blind": True}, "blind"),
        ({"architecture": "conv_bc", "teacher": "jepa-mini"}, "teacher"),
        ({"stem": "vae"}, "stem"),
        ({"image_size": 96}, "image_size"),
        ({"flow_prediction": "eps"}, "flow_prediction"),
        ({"action_conditioning": "film"}, "action_conditioning"),
    ]
    for overrides, field in cases:
        with pytest.raises(ModelConfigError) as err:
            PolicyConfig(**overrides).validate()
        assert err.value.field == field
    PolicyConfig(stem="dct", image_size=96).validate()  # the DCT path takes any multiple of 8
    assert resolve_config("quick", {"architecture": "conv_bc", "blind": "true"}).model.blind


def test_blind_control_builds_no_image_encoder_and_ignores_frames() -> None:
    cfg = PolicyConfig(architecture="conv_bc", blind=True, image_size=32, bc_hidden=32)
    model = build_policy(cfg).eval()
    assert model.encoders is None and not any("encoders" in k for k in model.state_dict())
    frames = torch.randint(0, 255, (2, 2, 32, 32, 3), dtype=torch.uint8)
    proprio = torch.randn(2, 18)
    text = ["push the cube"] * 2
    a = model.predict_chunk(frames, proprio, text)
    b = model.predict_chunk(torch.zeros_like(frames), proprio, text)
    assert a.shape == (2, 32, 4) and torch.equal(a, b)
    seeing = build_policy(PolicyConfig(architecture="conv_bc", image_size=32, bc_hidden=32))
    seeing.eval()
    assert not torch.equal(
        seeing.predict_chunk(frames, proprio, text),
        seeing.predict_chunk(torch.zeros_like(frames), proprio, text),
    )


def test_color_jitter_recolours_each_view_once_for_all_frames() -> None:
    from bench.training.augment import color_jitter

    gen = torch.Generator().manual_seed(0)
    frame = torch.randint(40, 200, (1, 1, 1, 8, 8, 3), generator=gen, dtype=torch.uint8)
    frames = frame.expand(6, 9, 2, 8, 8, 3).contiguous()  # the same image everywhere
    out = color_jitter(frames, 0.5, torch.Generator().manual_seed(1))
    assert out.shape == frames.shape and out.dtype == torch.uint8
    assert torch.equal(out, color_jitter(frames, 0.5, torch.Generator().manual_seed(1)))
    assert (out == out[:, :1]).all()  # every frame of a (window, view) gets the same change
    per_view = out[:, 0].float().mean(dim=(2, 3, 4))  # [windows, views] mean intensity
    assert per_view.unique().numel() == 12  # every (window, view) its own draw
    base = frame.float().mean()
    assert ((per_view / base > 0.2) & (per_view / base < 2.5)).all()
    assert torch.equal(color_jitter(frames, 0.0, torch.Generator()), frames)


def test_color_jitter_is_a_recipe_switch_of_every_family() -> None:
    from bench.core.errors import ConfigError

    for architecture in ("arps", "conv_bc"):
        cfg = resolve_config("quick", {"augment_color": 0.4, "architecture": architecture,
                                       "teacher": "none"})  # fmt: skip
        assert cfg.augment_color == 0.4
    assert resolve_config("quick", {}).augment_color == 0.0
    with pytest.raises(ConfigError, match="augment_color"):
        resolve_config("quick", {"augment_color": 1.5}).validate()
