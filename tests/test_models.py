"""The ARPS model family: shapes, masks, early termination, isolation of the action path."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from synthetic import SyntheticWindows

from bench.training.trainer import collate
from models.config import ModelConfigError, PolicyConfig
from models.policy import STAGES, ArpsPolicy, StageTimer
from models.text import HashedTextEncoder
from models.tokenizer import DCTTokenizer

TINY = dict(
    width=16,
    head_dim=8,
    video_layers=3,
    extract_layer=2,
    num_state_tokens=8,
    state_width=16,
    head_width=16,
    action_width=16,
    action_layers=2,
    predictor_blocks=2,
    text_dim=32,
    image_size=32,
)
TEACHER_DIM = 12


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny models run fastest on one thread; the machine's cores are shared."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def tiny(**overrides) -> PolicyConfig:
    return PolicyConfig(**{**TINY, **overrides})


def batch(n: int = 4, teacher_dim: int = TEACHER_DIM, size: int = 32) -> dict:
    ds = SyntheticWindows(n=n, size=size, teacher_dim=teacher_dim)
    return collate([ds[i] for i in range(n)])


VARIANTS = [
    {},
    {"teacher": "dino-mini", "teacher_dim": TEACHER_DIM},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "future_target": "near"},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "future_target": "present"},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "state_loss": "abs"},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "state_loss": "delta"},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "detach_predictor_input": True},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "extract_layer": 1},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "extract_layer": 3},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "video_loss_weight": 0.0},
    {"teacher": "jepa-mini", "teacher_dim": TEACHER_DIM, "num_state_tokens": 16},
    {"interface": "jepa_dense", "teacher": "jepa-mini", "teacher_dim": TEACHER_DIM},
    {"interface": "jepa_dense"},
    {"interface": "fast_wam"},
    {"action_out_init": "zero"},
]


@pytest.mark.parametrize(
    "overrides", VARIANTS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "default"
)
def test_every_variant_trains_and_predicts_with_the_right_shapes(overrides: dict) -> None:
    torch.manual_seed(0)
    cfg = tiny(**overrides)
    model = ArpsPolicy(cfg)
    b = batch()
    terms = model.compute_loss(b, torch.Generator().manual_seed(0))
    terms["loss"].backward()
    assert all(torch.isfinite(v) for v in terms.values())
    assert ("video" in terms) == (cfg.video_loss_weight > 0)
    expected_state = {f"state_h{h}_{t}" for h in cfg.horizons for t in cfg.state_terms}
    assert {k for k in terms if k.startswith("state_")} == expected_state
    if cfg.uses_teacher:
        preds = model.heads(model.interface(torch.randn(2, 128, cfg.width))[1])
        assert all(p.shape == (2, 128, TEACHER_DIM) for p in preds.values())
    z, memories = model.interface(torch.randn(2, 128, cfg.width))
    if cfg.interface == "arps":
        assert z.shape == (2, cfg.num_state_tokens, cfg.state_width)
        assert [m.shape[1] for m in memories.values()] == [
            cfg.num_state_tokens // len(cfg.horizons)
        ] * len(cfg.horizons)
    else:
        assert z.shape == (2, 128, cfg.width)
    inference = model.export_inference()
    chunk = inference.predict_chunk(b["frames"][:, 0], b["proprio"], b["instruction"])
    assert chunk.shape == (4, cfg.chunk, cfg.action_dim)
    assert chunk.abs().max() <= 1.0
    assert not any(k.startswith("heads.") for k in inference.state_dict())


def test_tokenizer_lays_two_views_side_by_side_and_averages_future_frames() -> None:
    tok = DCTTokenizer(dct_keep=4)
    frames = torch.zeros(1, 9, 2, 64, 64, 3, dtype=torch.uint8)
    frames[0, 0, 0, :8, :8] = 255  # top-left patch of the third-person view at s0
    frames[0, 0, 1, 56:, 56:] = 255  # bottom-right patch of the wrist view at s0
    lat = tok.encode_window(frames)
    assert lat.shape == (1, 3, 128, 48)
    changed = (lat[0, 0] - lat[0, 1]).abs().sum(-1) > 1e-4
    assert changed.nonzero().flatten().tolist() == [0, 127]  # row 0 col 0, row 7 col 15
    frames[0, 1:5] = 200
    lat = tok.encode_window(frames)
    singles = torch.stack([tok.encode_current(frames[:, s]) for s in range(1, 5)]).mean(0)
    torch.testing.assert_close(lat[:, 1], singles, atol=1e-5, rtol=1e-5)


def test_window_encoding_sums_uint8_frames_bit_identically_to_the_float_mean() -> None:
    from models.tokenizer import HORIZON_SLOTS, pixels_to_unit

    tok = DCTTokenizer(dct_keep=4)
    frames = torch.randint(0, 256, (3, 9, 2, 32, 32, 3), dtype=torch.uint8)
    x = frames.float()  # the encoding before the uint8 sums: a float copy of all nine frames
    times = torch.stack([x[:, slots].mean(dim=1) for slots in HORIZON_SLOTS], dim=1)
    reference = tok.tokenize(pixels_to_unit(times.flatten(0, 1))).view(3, 3, 128, -1)
    assert torch.equal(tok.encode_window(frames), reference)


def test_first_frame_causal_mask_keeps_current_features_independent_of_the_future() -> None:
    torch.manual_seed(0)
    model = ArpsPolicy(tiny()).eval()
    cur, text = torch.randn(2, 128, 48), torch.randn(2, 32)
    image = torch.rand(2, 2, 32, 32, 3) * 2 - 1
    t = torch.tensor([0.3, 0.8])
    h_a, v_a = model.video.forward_train(cur, torch.randn(2, 256, 48), t, text, 3, image)
    h_b, v_b = model.video.forward_train(
        cur, 5 * torch.randn(2, 256, 48), t.flip(0), text, 3, image
    )
    torch.testing.assert_close(h_a, h_b)
    assert not torch.allclose(v_a, v_b)  # the future tokens do see the (changed) future
    torch.testing.assert_close(
        h_a, model.video.encode_current(cur, text, 3, image), atol=1e-5, rtol=1e-5
    )


def test_inference_stops_the_video_expert_at_the_extraction_layer() -> None:
    torch.manual_seed(0)
    cfg = tiny(video_layers=4, extract_layer=2)
    model = ArpsPolicy(cfg).eval()
    calls = [0] * cfg.video_layers
    for index, block in enumerate(model.video.blocks):
        block.register_forward_hook(lambda *_a, i=index: calls.__setitem__(i, calls[i] + 1))
    b = batch(n=1)
    model.predict_chunk(b["frames"][:, 0], b["proprio"], b["instruction"])
    assert calls == [1, 1, 0, 0]
    exported = model.export_inference()
    assert len(exported.video.blocks) == 2
    assert not hasattr(exported.video, "out_proj")
    fast = ArpsPolicy(dataclasses.replace(cfg, interface="fast_wam")).eval()
    assert len(fast.export_inference().video.blocks) == 4  # Fast-WAM-style runs the full depth


def test_teacher_and_heads_never_enter_the_action_path() -> None:
    torch.manual_seed(0)
    model = ArpsPolicy(tiny(teacher="jepa-mini", teacher_dim=TEACHER_DIM))
    b = batch()
    gen = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    first = model.compute_loss(b, gen())
    b["teacher"] = torch.randn_like(b["teacher"]) * 10
    second = model.compute_loss(b, gen())
    assert torch.equal(first["action"], second["action"]) and torch.equal(
        first["video"], second["video"]
    )
    assert not torch.equal(first["state"], second["state"])
    noise = torch.randn(4, 32, 4)
    before = model.predict_chunk(b["frames"][:, 0], b["proprio"], b["instruction"], noise=noise)
    with torch.no_grad():
        for p in model.heads.parameters():
            p.add_(torch.randn_like(p))
    after = model.predict_chunk(b["frames"][:, 0], b["proprio"], b["instruction"], noise=noise)
    assert torch.equal(before, after)
    assert not any(k.startswith("heads.") for k in model.inference_state_dict())


def test_detached_predictor_input_sends_no_gradient_into_the_video_expert() -> None:
    torch.manual_seed(0)
    for detach, expect_grad in ((True, False), (False, True)):
        cfg = tiny(
            teacher="jepa-mini",
            teacher_dim=TEACHER_DIM,
            video_loss_weight=0.0,
            detach_predictor_input=detach,
        )
        model = ArpsPolicy(cfg)
        model.compute_loss(batch(), torch.Generator().manual_seed(0))["loss"].backward()
        grad = model.video.blocks[0].attn.qkv.weight.grad
        assert (grad is not None and grad.abs().sum() > 0) == expect_grad


@pytest.mark.parametrize("teacher", ["none", "jepa-mini"])
def test_losses_decrease_on_a_tiny_overfit(teacher: str) -> None:
    torch.manual_seed(0)
    cfg = tiny(teacher=teacher, teacher_dim=TEACHER_DIM if teacher != "none" else 0)
    model = ArpsPolicy(cfg)
    b = batch(n=8)
    opt = torch.optim.AdamW(model.parameters(), lr=5e-3)
    history = []
    for step in range(50):
        terms = model.compute_loss(b, torch.Generator().manual_seed(step % 4))
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        history.append({k: float(v.detach()) for k, v in terms.items()})
    first, last = history[:4], history[-4:]
    for key in history[0]:
        start = sum(h[key] for h in first) / 4
        end = sum(h[key] for h in last) / 4
        assert end < (0.5 if key == "action" else 0.8) * start, f"{key}: {start:.3f} -> {end:.3f}"


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"num_state_tokens": 9}, "num_state_tokens"),
        ({"state_loss": "delta"}, "state_loss"),
        ({"extract_layer": 4}, "extract_layer"),
        ({"extract_layer": 0}, "extract_layer"),
        ({"interface": "fast_wam", "teacher": "vjepa2"}, "teacher"),
        ({"interface": "jepa_dense", "detach_predictor_input": True}, "detach_predictor_input"),
        ({"teacher": "vjepa2", "future_target": "present", "state_loss": "delta"}, "state_loss"),
        ({"interface": "dense"}, "interface"),
        ({"width": 20}, "width"),
        ({"latent_dim": 40}, "latent_dim"),
        ({"text_encoder": "bert"}, "text_encoder"),
        ({"action_out_init": "small"}, "action_out_init"),
        ({"architecture": "conv_bc", "action_out_init": "zero"}, "action_out_init"),
    ],
)
def test_invalid_combinations_are_refused_naming_the_field(overrides: dict, field: str) -> None:
    with pytest.raises(ModelConfigError) as err:
        tiny(**overrides).validate()
    assert err.value.field == field and str(err.value).startswith(field)


def test_a_zero_output_layer_starts_at_the_mean_and_trains_its_readout_first() -> None:
    """`action_out_init=zero`: every predicted chunk starts at the normalised mean (zero), the
    first backward reaches the output layer only, and after one update the layers below learn."""
    torch.manual_seed(0)
    model = ArpsPolicy(tiny(action_out_init="zero"))
    assert not model.action.out.weight.any() and not model.action.out.bias.any()
    b = batch()
    chunk = model.export_inference().predict_chunk(b["frames"][:, 0], b["proprio"],
                                                   b["instruction"])  # fmt: skip
    assert chunk.abs().max() < 1e-6  # x0 = 0 at every Euler step, up to rounding
    model.compute_loss(b, torch.Generator().manual_seed(0))["loss"].backward()
    assert model.action.out.weight.grad.abs().sum() > 0
    assert all(not p.grad.any() for p in model.action.blocks.parameters() if p.grad is not None)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    optimizer.step()
    optimizer.zero_grad()
    model.compute_loss(b, torch.Generator().manual_seed(1))["loss"].backward()
    assert any(p.grad.abs().sum() > 0 for p in model.action.blocks.parameters())
    default = ArpsPolicy(tiny())
    assert default.action.out.weight.abs().sum() > 0


def test_a_teacher_model_needs_the_teacher_width() -> None:
    with pytest.raises(ModelConfigError, match="teacher_dim"):
        ArpsPolicy(tiny(teacher="jepa-mini"))


PARAPHRASES = {
    "pick up the red cube and lift it to the green target": [
        "grab the red block and raise it to the green marker",
        "take the red cube and lift it up to the green point",
        "the red cube: pick it up and bring it to the green target",
        "lift red cube",
    ],
    "push the red cube to the goal region": [
        "shove the red block to the target area",
        "slide the red cube onto the goal zone",
        "push red cube",
    ],
    "pull the red cube back to the goal region": [
        "drag the red block back to the target area",
        "draw the red cube toward the goal zone",
        "red cube back to goal",
    ],
    "stack the red cube on top of the green cube": [
        "put the red block on top of the green block",
        "place the red cube onto the green cube",
        "a tower with the red cube above the green cube is wanted",
    ],
}


def test_default_instruction_encoder_maps_paraphrases_near_their_own_instruction() -> None:
    enc = HashedTextEncoder(256)
    originals = list(PARAPHRASES)
    base = enc(originals)
    for index, original in enumerate(originals):
        for paraphrase in PARAPHRASES[original]:
            sims = base @ enc([paraphrase])[0]
            assert sims.argmax() == index, (paraphrase, sims.tolist())
            others = [p for o in originals if o != original for p in PARAPHRASES[o]]
            own = [p for p in PARAPHRASES[original] if p != paraphrase]
            own_sim = (enc(own) @ enc([paraphrase])[0]).mean()
            other_sim = (enc(others) @ enc([paraphrase])[0]).mean()
            assert own_sim > other_sim, paraphrase
    again = HashedTextEncoder(256)(originals)
    assert torch.equal(base, again)  # deterministic across instances (and processes)


def test_stage_timer_records_every_stage_of_predict_chunk() -> None:
    model = ArpsPolicy(tiny()).eval()
    b = batch(n=1)
    timer = StageTimer(torch.device("cpu"))
    model.predict_chunk(b["frames"][:, 0], b["proprio"], b["instruction"], timer=timer)
    assert set(timer.seconds) == set(STAGES) and all(v > 0 for v in timer.seconds.values())
