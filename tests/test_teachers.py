"""Teacher adapters and the field path: clip indices, pooling, the 128-position layout, the
published encoders' classes at tiny random sizes, clear errors, and the mini teachers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_episodes import write_dataset

from bench.core.errors import UserError
from bench.data.timeline import teacher_clip_indices
from bench.teachers import load_teacher, train_teacher
from bench.teachers.fields import clip_table, episode_field, view_grids
from bench.teachers.training import with_overrides
from models.teachers import GRID, TeacherAdapter, two_view_layout
from models.teachers.pixels import PixelAdapter

TINY = {"steps": 3, "batch_size": 4, "dim": 32, "depth": 1, "time_limit_s": None}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("teachers"), episodes_per_task=2, steps=40)


class ClipProbe(TeacherAdapter):
    """A video-kind adapter whose features are the frame indices it was given (frames carry
    their own index as pixel value), to see exactly which clip each endpoint gets."""

    name, dim, frame_wise = "clip-probe", 4, False

    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        index = frames[:, :, 0, 0, 0].float()  # [B, 4]
        return index[:, None, None, :].expand(-1, GRID, GRID, -1).clone()


def test_clip_indices_clamp_at_the_episode_start() -> None:
    table = clip_table(20)
    assert table[0].tolist() == [0, 0, 0, 0]
    assert table[5].tolist() == [0, 0, 1, 5]
    assert table[12].tolist() == [0, 4, 8, 12]
    assert table[19].tolist() == [7, 11, 15, 19]
    assert all((table[u] == teacher_clip_indices(u)).all() for u in range(20))


def test_video_teachers_see_the_causal_clip() -> None:
    frames = np.broadcast_to(np.arange(20, dtype=np.uint8)[:, None, None, None], (20, 2, 2, 3))
    grids = view_grids(ClipProbe(), np.ascontiguousarray(frames), batch_size=3)
    assert grids.shape == (20, GRID, GRID, 4)
    for u in (0, 3, 13, 19):
        assert grids[u, 0, 0].tolist() == teacher_clip_indices(u).astype(float).tolist()


def test_image_teachers_average_the_clip_frames() -> None:
    """Encoding each frame once and averaging per clip equals encoding the clip."""
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (15, 24, 20, 3), dtype=np.uint8)
    adapter = PixelAdapter()
    fast = view_grids(adapter, frames, batch_size=4)
    direct = adapter.encode(torch.from_numpy(frames[clip_table(15)]))
    torch.testing.assert_close(fast, direct)


def test_two_view_layout_puts_cameras_side_by_side() -> None:
    third = torch.zeros(1, GRID, GRID, 1)
    wrist = torch.zeros(1, GRID, GRID, 1)
    third[0, 2, 5], wrist[0, 7, 0] = 1.0, 2.0
    field = two_view_layout(third, wrist)[0, :, 0]
    assert field.shape == (128,)
    assert field[2 * 16 + 5] == 1.0 and field[7 * 16 + 8] == 2.0
    assert field.sum() == 3.0


def test_pixel_field_of_an_episode(dataset: Path) -> None:
    """The whole path on real files: a bright cell of the wrist camera lands in columns 8-15."""
    third = np.zeros((6, 32, 32, 3), np.uint8)
    wrist = np.zeros_like(third)
    wrist[:, 0:4, 28:32] = 255  # wrist camera, top row, last cell
    field = episode_field(PixelAdapter(), third, wrist)
    assert field.shape == (6, 128, 48) and field.dtype == np.float32
    energy = field.sum(-1)
    assert np.flatnonzero(energy[0]).tolist() == [15]


def _tiny_dinov2():
    transformers = pytest.importorskip("transformers")
    config = transformers.Dinov2Config(
        hidden_size=16,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=32,
        patch_size=4,
        image_size=64,
    )
    torch.manual_seed(0)
    return transformers.Dinov2Model(config).eval()


def _tiny_vjepa2():
    transformers = pytest.importorskip("transformers")
    config = transformers.VJEPA2Config(
        hidden_size=16,
        num_hidden_layers=1,
        num_attention_heads=2,
        patch_size=4,
        crop_size=64,
        frames_per_clip=4,
        tubelet_size=2,
        pred_hidden_size=16,
        pred_num_hidden_layers=1,
        pred_num_attention_heads=2,
        num_pooler_layers=1,
    )
    torch.manual_seed(0)
    return transformers.VJEPA2Model(config).eval()


def _block_means(tokens: torch.Tensor) -> torch.Tensor:
    """[t, 16, 16, D] -> [8, 8, D]: mean over time and over 2 x 2 patch blocks."""
    t, h, w, d = tokens.shape
    return tokens.reshape(t, 8, h // 8, 8, w // 8, d).mean(dim=(0, 2, 4))


def test_dinov2_field_path() -> None:
    from models.teachers.base import to_float_images
    from models.teachers.hf import Dinov2Adapter

    model = _tiny_dinov2()
    adapter = Dinov2Adapter(model, image_size=64)  # 16 x 16 patches
    frames = np.random.default_rng(1).integers(0, 256, (9, 30, 36, 3), dtype=np.uint8)
    field = episode_field(adapter, frames, frames[::-1].copy())
    assert field.shape == (9, 128, 16)
    with torch.no_grad():  # endpoint 6: clip (0, 0, 2, 6), each frame alone, patch tokens only
        x = to_float_images(torch.from_numpy(frames[[0, 0, 2, 6]]), 64)
        patches = model(pixel_values=x).last_hidden_state[:, 1:].reshape(4, 16, 16, 16)
    expected = _block_means(patches)
    np.testing.assert_allclose(field[6].reshape(8, 16, 16)[:, :8], expected.numpy(), atol=1e-5)


def test_vjepa2_field_path() -> None:
    from models.teachers.base import to_float_images
    from models.teachers.hf import VJEPA2Adapter

    model = _tiny_vjepa2()
    adapter = VJEPA2Adapter(model)
    frames = np.random.default_rng(2).integers(0, 256, (14, 40, 40, 3), dtype=np.uint8)
    wrist = np.zeros_like(frames)
    field = episode_field(adapter, frames, wrist, batch_size=5)
    assert field.shape == (14, 128, 16)
    with torch.no_grad():  # endpoint 13: clip (1, 5, 9, 13) as one video, 2 tubelet times
        x = to_float_images(torch.from_numpy(frames[[1, 5, 9, 13]]), 64)[None]
        hidden = model(pixel_values_videos=x, skip_predictor=True).last_hidden_state
    expected = _block_means(hidden.reshape(2, 16, 16, 16))
    np.testing.assert_allclose(field[13].reshape(8, 16, 16)[:, :8], expected.numpy(), atol=1e-5)


def test_pretrained_teacher_loads_from_a_local_directory(dataset: Path, tmp_path: Path) -> None:
    model = _tiny_dinov2()
    model.save_pretrained(tmp_path / "dinov2-tiny")
    adapter = load_teacher("dinov2", dataset, weights=tmp_path / "dinov2-tiny", device="cpu")
    assert adapter.dim == 16
    for name, param in model.state_dict().items():
        torch.testing.assert_close(adapter.model.state_dict()[name], param)


@pytest.mark.parametrize(
    "name,repo", [("dinov2", "facebook/dinov2-large"), ("vjepa2", "facebook/vjepa2-vitl-fpc64-256")]
)
def test_missing_pretrained_model_gives_a_clear_error(dataset, tmp_path, monkeypatch, name, repo):
    pytest.importorskip("transformers")
    from huggingface_hub import constants

    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "empty-hub"))
    monkeypatch.delenv(f"ARPS_{name.upper()}_WEIGHTS", raising=False)
    with pytest.raises(UserError) as err:
        load_teacher(name, dataset)
    message = str(err.value)
    for needed in (
        repo,
        "config.json and model.safetensors",
        "--weights DIR",
        f"ARPS_{name.upper()}_WEIGHTS",
        "empty-hub",
        "huggingface-cli download",
    ):
        assert needed in message
    with pytest.raises(UserError, match="has no config.json"):
        load_teacher(name, dataset, weights=tmp_path)


def test_missing_vggt_package_gives_a_clear_error(dataset: Path) -> None:
    try:
        import vggt  # noqa: F401
    except ImportError:
        with pytest.raises(UserError, match="official `vggt` package"):
            load_teacher("vggt", dataset)
    else:
        pytest.skip("the vggt package is installed here")


def test_unknown_teacher_names_the_known_ones(dataset: Path) -> None:
    with pytest.raises(UserError, match="jepa-mini, dino-mini, geom-mini"):
        load_teacher("clip", dataset)


@pytest.mark.parametrize("name", ["jepa-mini", "dino-mini", "geom-mini"])
def test_mini_teacher_trains_saves_and_serves(dataset: Path, tmp_path: Path, name: str) -> None:
    out = train_teacher(
        name, dataset, out=tmp_path / name, args=with_overrides("quick", **TINY), progress=False
    )
    assert (out / "model.safetensors").is_file()
    meta = json.loads((out / "config.json").read_text())
    assert meta["name"] == name and meta["training"]["steps_done"] == 3
    assert np.isfinite(meta["training"]["final_loss"])
    adapter = load_teacher(name, dataset, weights=out)
    assert adapter.frame_wise == (name != "jepa-mini")
    frames = np.random.default_rng(0).integers(0, 256, (7, 32, 32, 3), dtype=np.uint8)
    field = episode_field(adapter, frames, frames)
    assert field.shape == (7, 128, 32) and np.isfinite(field).all()


def test_missing_mini_teacher_says_how_to_train_it(dataset: Path) -> None:
    with pytest.raises(UserError, match="perturbation-suite teacher-train geom-mini --data"):
        load_teacher("geom-mini", dataset)


def test_interrupted_training_resumes(dataset: Path, tmp_path: Path, monkeypatch) -> None:
    import bench.teachers.training as train_module

    args = with_overrides("quick", **{**TINY, "steps": 4}, checkpoint_every_s=0.0)
    real_save = train_module.save_mini

    def crash(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "save_mini", crash)
    with pytest.raises(KeyboardInterrupt):
        train_teacher("dino-mini", dataset, out=tmp_path, args=args, progress=False)
    assert (tmp_path / "train_state.ckpt").is_file()
    assert not (tmp_path / "model.safetensors").exists()
    monkeypatch.setattr(train_module, "save_mini", real_save)
    train_teacher("dino-mini", dataset, out=tmp_path, args=args, progress=False)
    info = json.loads((tmp_path / "config.json").read_text())["training"]
    assert info["resumed_from_step"] == 4 and info["steps_done"] == 4
    assert not (tmp_path / "train_state.ckpt").exists()


def test_schedule_anneals_by_the_time_cap_when_it_comes_first():
    """A run the time cap stops early still ends at a low learning rate and EMA momentum 1."""
    from bench.teachers.training import _schedules

    args = with_overrides("quick", steps=1000, time_limit_s=100.0)
    lr_mid, _ = _schedules(500, args, elapsed_s=10.0)
    lr_end, momentum_end = _schedules(200, args, elapsed_s=100.0)
    assert lr_mid == pytest.approx(args.lr * 0.5 * (1 + np.cos(np.pi * 0.5)))
    assert lr_end == pytest.approx(0.0, abs=1e-12) and momentum_end == pytest.approx(1.0)
    uncapped = with_overrides("quick", steps=1000, time_limit_s=None)
    assert _schedules(500, uncapped, elapsed_s=1e9)[0] == pytest.approx(lr_mid)


class AggregatorContract(torch.nn.Module):
    """Follows VGGT's documented aggregator contract: images [B, S, 3, H, W] in [0, 1] ->
    (per-block tokens [B, S, 1 + registers + patches, 2C] = frame half | global half, index of
    the first patch token); `camera_token` [1, 2, 1, C], `patch_size`. Special tokens carry
    1e6 and the frame half -1e6, so a field that kept either would show it; the global half of
    patch p of frame s is (s, p, mean pixel value)."""

    def __init__(self, dim: int = 3, patch: int = 14, registers: int = 4) -> None:
        super().__init__()
        self.patch_size, self.registers = patch, registers
        self.camera_token = torch.nn.Parameter(torch.zeros(1, 2, 1, dim))
        self.seen: tuple[int, ...] = ()
        self.pixel_range = (0.0, 0.0)

    def forward(self, images: torch.Tensor):
        b, s, _, h, w = images.shape
        self.seen = tuple(images.shape)
        self.pixel_range = (images.min().item(), images.max().item())
        g, dim = h // self.patch_size, self.camera_token.shape[-1]
        frame = torch.arange(s, dtype=torch.float32).view(1, s, 1).expand(b, s, g * g)
        position = torch.arange(g * g, dtype=torch.float32).view(1, 1, -1).expand(b, s, -1)
        value = images.mean(dim=(2, 3, 4))[:, :, None].expand(-1, -1, g * g)
        patches = torch.stack([frame, position, value], dim=-1)[..., :dim]
        special = torch.full((b, s, 1 + self.registers, dim), 1e6)
        global_half = torch.cat([special, patches], dim=2)
        tokens = torch.cat([torch.full_like(global_half, -1e6), global_half], dim=-1)
        return [tokens * 0, tokens], 1 + self.registers


def test_vggt_adapter_keeps_the_global_half_of_the_last_block_patch_tokens() -> None:
    from models.teachers.vggt import VGGTAdapter

    model = torch.nn.Module()
    model.aggregator = AggregatorContract()
    adapter = VGGTAdapter(model, image_size=56)  # 4 x 4 patches of 14 pixels
    frames = torch.full((2, 4, 32, 32, 3), 255, dtype=torch.uint8)
    frames[1] = 0
    field = adapter.encode(frames)
    assert adapter.dim == 3 and field.shape == (2, GRID, GRID, 3)
    assert model.aggregator.seen == (2, 4, 3, 56, 56)
    assert model.aggregator.pixel_range == (0.0, 1.0)  # [0, 1], VGGT normalises itself
    assert torch.allclose(field[..., 0], torch.full((2, GRID, GRID), 1.5))  # mean frame index
    # 4 x 4 patches pooled to 8 x 8: each cell repeats its patch, row-major patch index.
    expected = torch.arange(16, dtype=torch.float32).view(4, 4)
    expected = expected.repeat_interleave(2, 0).repeat_interleave(2, 1)
    assert torch.allclose(field[0, ..., 1], expected)
    assert torch.allclose(field[:, 0, 0, 2], torch.tensor([1.0, 0.0]))


def test_no_profile_caps_teacher_training_by_wall_clock():
    """A wall-clock cap made the quick teacher (and every checkpoint trained on it) depend on
    the machine's speed: 81 of 300 steps on a loaded machine, 197 on a quiet one."""
    from bench.teachers.training import PROFILES

    assert {name: args.time_limit_s for name, args in PROFILES.items()} == {
        name: None for name in PROFILES
    }
