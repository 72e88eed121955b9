"""The `paper` profile at the report's sizes, shape-checked on the meta device (no memory used)."""

from __future__ import annotations

import dataclasses

import torch

from bench.training.trainer import resolve_config
from models.policy import ArpsPolicy


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_paper_profile_has_the_reports_sizes_and_runs_on_the_meta_device() -> None:
    cfg = dataclasses.replace(
        resolve_config("paper").model, teacher="vjepa2", teacher_dim=1024, image_size=256
    )
    assert (cfg.width, cfg.video_layers, cfg.extract_layer, cfg.width // cfg.head_dim) == (
        3072,
        30,
        15,
        24,
    )
    assert round(cfg.mlp_ratio * cfg.width) == 14336  # Wan2.2-TI2V-5B's FFN width
    assert (cfg.num_state_tokens, cfg.predictor_blocks, cfg.state_width) == (32, 3, 1024)
    assert (cfg.chunk, cfg.flow_steps, cfg.time_shift, cfg.latent_dim) == (32, 10, 5.0, 48)
    with torch.device("meta"):
        model = ArpsPolicy(cfg)
        # Self-attention + FFN of Wan2.2-5B's 30 blocks (its text cross-attention is replaced by
        # one instruction token): 3.8B parameters; the action expert is 1B-class.
        assert 3.6e9 < count(model.video) < 4.0e9
        assert 0.9e9 < count(model.action) < 1.1e9
        b, size = 2, 256
        batch = {
            "frames": torch.zeros(b, 9, 2, size, size, 3, dtype=torch.uint8),
            "actions": torch.zeros(b, 32, 4),
            "action_pad": torch.zeros(b, 32, dtype=torch.bool),
            "proprio": torch.zeros(b, 18),
            "instruction": ["pick up the red cube and lift it to the green target"] * b,
            "teacher": torch.zeros(b, 3, 128, 1024),
        }
        terms = model.compute_loss(batch)
        assert {"video", "action", "state", "state_h1_abs", "state_h2_delta"} <= set(terms)
        assert all(t.shape == () for t in terms.values())
        h = model.video.encode_current(
            torch.zeros(b, 128, 48), torch.zeros(b, 256), 15, torch.zeros(b, 2, size, size, 3)
        )
        assert h.shape == (b, 128, 3072)
        z, _ = model.interface(h)
        assert z.shape == (b, 32, 1024)
        chunk = model.predict_chunk(batch["frames"][:, 0], batch["proprio"], batch["instruction"])
        assert chunk.shape == (b, 32, 4)
        inference = ArpsPolicy(cfg, inference_only=True)
        assert len(inference.video.blocks) == 15 and inference.heads is None
