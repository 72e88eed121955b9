"""Image corruptions of the third-person camera (Gaussian noise, Gaussian blur, motion blur, fog,
JPEG), graded by severity 1..5 and deterministic given a seed. Pure numpy/scipy/Pillow."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image
from scipy import ndimage

# Severity tables, index = severity - 1. Spatial sizes are for images of up to 128 pixels and grow
# with larger images.
GAUSS_SIGMA = (0.04, 0.08, 0.12, 0.18, 0.26)  # std of additive noise, fraction of full range
BLUR_SIGMA = (0.6, 1.0, 1.5, 2.2, 3.0)  # pixels at 128 px
MOTION_LENGTH = (3, 5, 9, 13, 17)  # pixels at 128 px
FOG_DENSITY = (0.25, 0.4, 0.55, 0.7, 0.85)  # haze opacity at the far edge
JPEG_QUALITY = (25, 15, 10, 7, 4)


def corrupt(image: np.ndarray, kind: str, severity: int, seed: int) -> np.ndarray:
    """Returns a corrupted copy of a uint8 [H, W, 3] image."""
    if not 1 <= severity <= 5:
        raise ValueError(f"severity must be in 1..5, got {severity}")
    fn = CORRUPTIONS.get(kind)
    if fn is None:
        raise ValueError(f"unknown corruption {kind!r} (known: {', '.join(CORRUPTIONS)})")
    out = fn(image.astype(np.float32) / 255.0, severity - 1, np.random.default_rng(seed))
    return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _scale(image: np.ndarray) -> float:
    return max(1.0, image.shape[0] / 128.0)


def gaussian_noise(x: np.ndarray, s: int, rng: np.random.Generator) -> np.ndarray:
    return x + rng.normal(0.0, GAUSS_SIGMA[s], size=x.shape).astype(np.float32)


def gaussian_blur(x: np.ndarray, s: int, rng: np.random.Generator) -> np.ndarray:
    sigma = BLUR_SIGMA[s] * _scale(x)
    return ndimage.gaussian_filter(x, sigma=(sigma, sigma, 0), mode="nearest")


def motion_blur(x: np.ndarray, s: int, rng: np.random.Generator) -> np.ndarray:
    """A line kernel of seeded direction: the camera moved during the exposure."""
    length = max(3, int(round(MOTION_LENGTH[s] * _scale(x))) | 1)
    angle = rng.uniform(0, np.pi)
    kernel = np.zeros((length, length), np.float32)
    c = length // 2
    for t in np.linspace(-c, c, 4 * length):
        kernel[int(round(c + t * np.sin(angle))), int(round(c + t * np.cos(angle)))] = 1.0
    kernel /= kernel.sum()
    return np.stack(
        [ndimage.convolve(x[..., i], kernel, mode="nearest") for i in range(3)], axis=-1
    )


def fog(x: np.ndarray, s: int, rng: np.random.Generator) -> np.ndarray:
    """Haze that thickens towards the top of the image (farther away) with seeded patchiness."""
    h, w = x.shape[:2]
    patches = ndimage.zoom(rng.uniform(0.7, 1.0, size=(4, 4)), (h / 4, w / 4), order=1)[:h, :w]
    depth_ramp = np.linspace(1.0, 0.45, h)[:, None]
    alpha = (FOG_DENSITY[s] * depth_ramp * patches)[..., None].astype(np.float32)
    haze = np.float32(0.82)
    return x * (1.0 - alpha) + haze * alpha


def jpeg(x: np.ndarray, s: int, rng: np.random.Generator) -> np.ndarray:
    buf = io.BytesIO()
    Image.fromarray(np.clip(x * 255 + 0.5, 0, 255).astype(np.uint8)).save(
        buf, format="JPEG", quality=JPEG_QUALITY[s]
    )
    return np.asarray(Image.open(buf), dtype=np.float32) / 255.0


CORRUPTIONS = {
    "gaussian_noise": gaussian_noise,
    "gaussian_blur": gaussian_blur,
    "motion_blur": motion_blur,
    "fog": fog,
    "jpeg": jpeg,
}


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB between two uint8 images."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


# Expected PSNR (dB) against the clean image, per kind and severity, calibrated on 64-pixel
# third-person renders of the default tabletop scene; a corrupted image should fall within
# +-PSNR_TOLERANCE of these. Severity always lowers PSNR.
PSNR_CENTRES = {
    "gaussian_noise": (28.0, 22.0, 18.6, 15.3, 12.6),
    "gaussian_blur": (29.8, 25.6, 24.0, 23.0, 22.3),
    "motion_blur": (26.8, 24.2, 23.4, 22.6, 22.2),
    "fog": (24.4, 20.3, 17.5, 15.4, 13.7),
    "jpeg": (25.4, 24.4, 23.2, 22.2, 20.5),
}
PSNR_TOLERANCE = 3.5


def psnr_band(kind: str, severity: int) -> tuple[float, float]:
    centre = PSNR_CENTRES[kind][severity - 1]
    return centre - PSNR_TOLERANCE, centre + PSNR_TOLERANCE
