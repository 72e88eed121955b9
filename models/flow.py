"""Rectified-flow matching shared by the video and action experts.

Convention (as in pi0 / Wan): x_t = t * noise + (1 - t) * x0, so t = 1 is pure noise and the
velocity is v = noise - x0. Sampling integrates from t = 1 to t = 0 with Euler steps on a time
grid warped by the shift s (more steps where the signal is still mostly noise).

What the network outputs (`prediction`):
- `x0`: the clean sample; the sampler turns it into v = (x_t - x0_hat) / t. Trained on the x0
  error. At the small widths trained here this learns several times faster than predicting v:
  a v-network must carry the unit-variance noise from its input to its output through every
  block, and at high noise (where the shifted schedule puts most training times) that
  pass-through dominates the loss and the gradients while the clean signal (actions of scale
  ~0.3, future latents) is a small correction on top (docs/models.md). "Back to Basics: Let
  Denoising Generative Models Denoise" (Li & He, 2025) makes the same argument at scale.
- `velocity`: v itself (pi0, Wan), trained on the v error.
"""

from __future__ import annotations

from collections.abc import Callable

import torch


def shift_time(t: torch.Tensor, shift: float) -> torch.Tensor:
    """The SD3 / Wan time shift t' = s t / (1 + (s - 1) t); s > 1 pushes times toward noise."""
    return shift * t / (1.0 + (shift - 1.0) * t)


def sample_times(n: int, shift: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """Training times: uniform in (0, 1), then shifted like the inference schedule."""
    u = torch.rand(n, generator=generator).clamp(1e-4, 1.0 - 1e-4)
    return shift_time(u, shift)


def noisy_sample(x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """x_t for per-sample times t [B] broadcast over the remaining dims of x0."""
    t = t.view(-1, *([1] * (x0.dim() - 1)))
    return t * noise + (1.0 - t) * x0


PREDICTIONS = ("x0", "velocity")
MIN_TIME = 0.05  # x0 -> v divides by t; the sampler's last step lands exactly on x0_hat anyway


def velocity_target(x0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    return noise - x0


def training_target(x0: torch.Tensor, noise: torch.Tensor, prediction: str) -> torch.Tensor:
    """What a network of the given `prediction` is regressed onto."""
    return x0 if prediction == "x0" else velocity_target(x0, noise)


def to_velocity(
    output: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor, prediction: str
) -> torch.Tensor:
    """The velocity implied by a network output at (x_t, t); t [B] broadcasts over x_t."""
    if prediction != "x0":
        return output
    t = t.view(-1, *([1] * (x_t.dim() - 1))).clamp_min(MIN_TIME)
    return (x_t - output) / t


def euler_schedule(steps: int, shift: float) -> torch.Tensor:
    """The steps + 1 times from 1 to 0 visited by the sampler."""
    return shift_time(torch.linspace(1.0, 0.0, steps + 1), shift)


@torch.no_grad()
def euler_sample(
    velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    noise: torch.Tensor,
    steps: int,
    shift: float,
) -> torch.Tensor:
    """Integrates dx/dt = v(x, t) from noise at t = 1 to a sample at t = 0."""
    times = euler_schedule(steps, shift).to(noise.device)
    x = noise
    for t_now, t_next in zip(times[:-1], times[1:], strict=True):
        t_batch = t_now.expand(x.shape[0])
        x = x + (t_next - t_now) * velocity(x, t_batch)
    return x
