"""Domain randomisation for SynthStreet: natural-image textures on every surface and camera photometry.

SynthStreet alone teaches a palette: a handful of colours per class, smooth surfaces, one tone curve.
Real photographs differ in every one of those, so a network trained on it continues the palette
instead of the photograph. This module perturbs a finished scene so that colour and texture stop
predicting the class, while the geometry (and so the labels) stays exact:

- texture: each surface class gets, with some probability, 1/f-spectrum ("pink") noise and/or a
  dead-leaves image blended in; both have the scale-invariant statistics of natural images, which
  is why they transfer to real images for low-level tasks (Baradad et al. 2021, "Learning to see by
  looking at noise"; Madhusudana et al. for dead leaves);
- photometric: white balance, colour cast, exposure, gamma, saturation, lens blur, vignetting,
  sensor noise (read + shot) and JPEG artefacts, each drawn per image.

Every draw comes from its own stream, ``np.random.default_rng([seed, RANDOMISATION_STREAM])``: the
scene's own draws are untouched, so a seed renders the same scene with or without randomisation,
and with it the output is again bit for bit a function of the seed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from model.labels import NUM_CLASSES

RANDOMISATION_STREAM = 0x5EED_DA7A  # the second entropy word: a stream no scene draw uses


@dataclass(frozen=True)
class DomainRandomisation:
    texture_probability: float = 0.6  # per surface class
    pink_amplitude: tuple[float, float] = (3.0, 24.0)  # grey levels (std of the luminance field)
    pink_chroma: tuple[float, float] = (0.0, 0.35)  # colour fields' std relative to the luminance field
    dead_leaves_blend: tuple[float, float] = (0.1, 0.6)
    dead_leaves_probability: float = 0.5  # per textured class: dead leaves on top of the pink noise
    white_balance: float = 0.25  # log-uniform per-channel gains within exp(±this)
    cast: float = 18.0  # grey levels, per channel
    exposure: tuple[float, float] = (0.55, 1.6)
    gamma: tuple[float, float] = (0.7, 1.45)
    saturation: tuple[float, float] = (0.35, 1.6)
    blur_probability: float = 0.5
    blur_sigma: tuple[float, float] = (0.3, 1.6)
    vignette: tuple[float, float] = (0.0, 0.5)
    read_noise: tuple[float, float] = (0.0, 6.0)  # grey levels
    shot_noise: tuple[float, float] = (0.0, 0.6)  # × sqrt(grey level)
    jpeg_probability: float = 0.5
    jpeg_quality: tuple[int, int] = (30, 95)

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


def pink_noise(rng: np.random.Generator, height: int, width: int, channels: int = 3, exponent: float = 1.0):
    """Zero-mean, unit-std noise float32 [H, W, C] with a 1/f^exponent amplitude spectrum."""
    small_h, small_w = max(8, height // 2), max(8, width // 2)  # half resolution: the spectrum is low-pass anyway
    fy = np.fft.fftfreq(small_h)[:, None]
    fx = np.fft.rfftfreq(small_w)[None, :]
    radius = np.hypot(fy, fx)
    radius[0, 0] = 1.0
    amplitude = radius**-exponent
    amplitude[0, 0] = 0.0
    fields = []
    for _ in range(channels):
        white = rng.standard_normal((small_h, small_w))
        field = np.fft.irfft2(np.fft.rfft2(white) * amplitude, s=(small_h, small_w))
        fields.append((field - field.mean()) / max(field.std(), 1e-9))
    noise = np.stack(fields, axis=-1).astype(np.float32)
    return cv2.resize(noise, (width, height), interpolation=cv2.INTER_LINEAR).reshape(height, width, channels)


def dead_leaves(rng: np.random.Generator, height: int, width: int, count: int | None = None) -> np.ndarray:
    """A dead-leaves image uint8 [H, W, 3]: occluding discs with power-law radii (r⁻³) and random colours.

    ``count`` defaults to enough discs to cover the frame several times over (the model's limit).
    """
    image = np.zeros((height, width, 3), dtype=np.uint8)
    image[:] = rng.integers(0, 256, 3, dtype=np.uint8)
    r_min, r_max = max(1.5, min(height, width) / 120), min(height, width) / 3
    if count is None:
        count = int(6 * height * width / (math.pi * r_min**2 * 2 * math.log(r_max / r_min) + 1))
    u = rng.random(count)
    # inverse CDF of p(r) ∝ r⁻³ on [r_min, r_max]
    radii = (r_min**-2 - u * (r_min**-2 - r_max**-2)) ** -0.5
    centres_x = rng.uniform(0, width, count)
    centres_y = rng.uniform(0, height, count)
    base = rng.integers(0, 256, 3)
    colours = np.clip(base + rng.normal(0, 70, (count, 3)), 0, 255).astype(np.int64)
    for x, y, r, colour in zip(centres_x, centres_y, radii, colours, strict=True):
        cv2.circle(image, (int(x), int(y)), max(1, int(r)), tuple(int(c) for c in colour), -1, cv2.LINE_8)
    return image


def surface_textures(
    rng: np.random.Generator, image: np.ndarray, label: np.ndarray, settings: DomainRandomisation
) -> np.ndarray:
    """Blend pink noise and dead leaves into a random subset of the surface classes (float32 out)."""
    height, width = label.shape
    pink_lut = np.zeros(256, dtype=np.float32)
    leaves_lut = np.zeros(256, dtype=np.float32)
    for class_id in range(NUM_CLASSES):
        if rng.random() < settings.texture_probability:
            pink_lut[class_id] = rng.uniform(*settings.pink_amplitude)
            if rng.random() < settings.dead_leaves_probability:
                leaves_lut[class_id] = rng.uniform(*settings.dead_leaves_blend)
    out = image.astype(np.float32)
    fields = pink_noise(rng, height, width, 3, exponent=float(rng.uniform(0.8, 1.4)))
    chroma = float(rng.uniform(*settings.pink_chroma))
    # mostly luminance, as natural textures are: field 0 in every channel, the others as colour
    pink = fields[..., :1] + chroma * np.concatenate([fields[..., 1:], -fields[..., 1:].sum(-1, keepdims=True)], -1)
    out += pink * np.take(pink_lut, label)[..., None]
    if leaves_lut.any():
        leaves = dead_leaves(rng, height, width).astype(np.float32)
        blend = np.take(leaves_lut, label)[..., None]
        out = out * (1.0 - blend) + leaves * blend
    return out


def photometric(rng: np.random.Generator, image: np.ndarray, settings: DomainRandomisation) -> np.ndarray:
    """Camera-like colour, tone, blur, vignetting, noise and compression; float32 [0, 255] in, uint8 out."""
    height, width = image.shape[:2]
    out = np.clip(image, 0, 255).astype(np.float32) / 255.0
    gains = np.exp(rng.uniform(-settings.white_balance, settings.white_balance, 3)).astype(np.float32)
    cast = (rng.uniform(-settings.cast, settings.cast, 3) / 255.0).astype(np.float32)
    exposure = float(math.exp(rng.uniform(math.log(settings.exposure[0]), math.log(settings.exposure[1]))))
    out = np.clip(out * gains * exposure + cast, 0.0, 1.0)
    out = out ** float(rng.uniform(*settings.gamma))
    grey = out.mean(axis=2, keepdims=True)
    out = np.clip(grey + (out - grey) * float(rng.uniform(*settings.saturation)), 0.0, 1.0)
    if rng.random() < settings.blur_probability:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(*settings.blur_sigma)))
    strength = float(rng.uniform(*settings.vignette))
    ys = (np.arange(height, dtype=np.float32) - height / 2) / (height / 2)
    xs = (np.arange(width, dtype=np.float32) - width / 2) / (width / 2)
    out = out * (1.0 - strength * 0.5 * (xs[None, :] ** 2 + ys[:, None] ** 2))[..., None]
    out *= 255.0
    read, shot = float(rng.uniform(*settings.read_noise)), float(rng.uniform(*settings.shot_noise))
    sigma = np.sqrt(read**2 + shot**2 * np.maximum(out, 0.0))
    out += rng.standard_normal(out.shape, dtype=np.float32) * sigma
    result = np.clip(np.round(out), 0, 255).astype(np.uint8)
    if rng.random() < settings.jpeg_probability:
        quality = int(rng.integers(settings.jpeg_quality[0], settings.jpeg_quality[1] + 1))
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(result, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            result = cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return result


def randomisation_rng(seed: int) -> np.random.Generator:
    return np.random.default_rng([seed, RANDOMISATION_STREAM])


def randomise(image: np.ndarray, label: np.ndarray, seed: int, settings: DomainRandomisation) -> np.ndarray:
    """A finished SynthStreet scene (RGB uint8) → its randomised version (RGB uint8), same labels."""
    rng = randomisation_rng(seed)
    return photometric(rng, surface_textures(rng, image, label, settings), settings)
