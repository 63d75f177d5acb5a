"""A person detector: noisy boxes, misses that depend on visibility, a few false positives.

What a real detector (YOLO-like) does that matters downstream:
- its box covers the *visible* part of a person, so a person whose legs are hidden gets a
  box bottom too high in the image, which back-projects too far away (`amodal = 0`);
- its box edges jitter by a few pixels, relatively more for small (far) boxes;
- it misses people that are mostly hidden or tiny, with a smooth (logistic) dependence
  on the visible fraction;
- now and then it fires on background; such boxes look like a person of nominal size
  somewhere on the ground ahead;
- it gives each box an appearance embedding (what a re-identification network of a
  BoT-SORT-like tracker computes): the person's own unit vector plus noise that grows as
  less of the person is visible, so a half-hidden person looks like anybody.
All random draws are made for every (step, person) slot at once, so the stream of random
numbers does not depend on who happens to be visible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egotraj_bench.egosim.camera import Camera, ImageBoxes, person_boxes
from egotraj_bench.egosim.visibility import Visibility


@dataclass(frozen=True)
class DetectorConfig:
    """Box noise, miss model and false-positive rate."""

    pixel_noise: float = 1.0  # std (px) of each box edge for a box `reference_height` tall
    reference_height: float = 200.0
    noise_exponent: float = 0.5  # std grows as (reference_height / box height) ** exponent
    max_pixel_noise: float = 8.0
    miss_half_fraction: float = 0.35  # visible fraction at which half of the people are missed
    miss_slope: float = 0.08  # width of the logistic miss curve
    max_detection_rate: float = 0.97  # even a fully visible person is sometimes missed
    min_box_height: float = 10.0  # px; smaller boxes are never detected
    amodal: float = 0.0  # 0: box of the visible part; 1: box of the whole body
    false_positive_rate: float = 0.05  # expected false positives per step
    false_positive_range: tuple[float, float] = (2.0, 12.0)  # metres ahead
    appearance_dim: int = 16  # length of the appearance embeddings (0: none)
    appearance_noise: float = 0.4  # embedding noise of a fully visible person
    appearance_noise_hidden: float = 1.5  # extra embedding noise as the visible fraction drops to 0


@dataclass(frozen=True, eq=False)
class Detections:
    """All detections of one observer run, as flat arrays sorted by step."""

    step: np.ndarray  # [D] int
    person: np.ndarray  # [D] int, column of the person in the run; -1 for a false positive
    box: np.ndarray  # [D, 4] x0, y0, x1, y1 px (NaN when the person cannot be imaged)
    visible_area: np.ndarray  # [D] px of the visible body (what a segmentation mask would count)
    embedding: np.ndarray | None = None  # [D, E] unit appearance vectors (None: no appearance cue)

    def __len__(self) -> int:
        return int(self.step.shape[0])

    @property
    def bottom_centre(self) -> np.ndarray:
        """[D, 2] the pixel that is back-projected to the ground."""
        return np.stack([0.5 * (self.box[:, 0] + self.box[:, 2]), self.box[:, 3]], axis=1)


def detection_probability(visible_fraction: np.ndarray, box_height: np.ndarray,
                          config: DetectorConfig) -> np.ndarray:
    """Logistic in the visible fraction, zero for boxes below the minimum height."""
    with np.errstate(over="ignore"):
        logistic = 1.0 / (1.0 + np.exp(-(visible_fraction - config.miss_half_fraction) / config.miss_slope))
    ok = (visible_fraction > 0) & (np.nan_to_num(box_height) >= config.min_box_height)
    return np.where(ok, config.max_detection_rate * logistic, 0.0)


def pixel_noise_std(box_height: np.ndarray, config: DetectorConfig) -> np.ndarray:
    """Std (px) of the box edges: larger for smaller boxes, capped."""
    height = np.maximum(np.nan_to_num(box_height, nan=config.reference_height), 1.0)
    std = config.pixel_noise * (config.reference_height / height) ** config.noise_exponent
    return np.minimum(std, config.max_pixel_noise)


def unit(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.maximum(np.linalg.norm(vectors, axis=-1, keepdims=True), 1e-12)


def detect(boxes: ImageBoxes, visibility: Visibility, camera: Camera, position: np.ndarray,
           heading: np.ndarray, config: DetectorConfig, rng: np.random.Generator,
           appearance: np.ndarray | None = None) -> Detections:
    """Detections of every step of one run (observer `position` [T, 2], `heading` [T]).

    `appearance` [T, P, E] holds each person's identity vector (None: no embeddings).
    """
    steps, count = visibility.in_view.shape
    full = boxes.box
    seen = visibility.visible_box
    reported = np.where(np.isfinite(seen), (1.0 - config.amodal) * seen + config.amodal * full, full)
    height = reported[..., 3] - reported[..., 1]
    draw = rng.random((steps, count))
    noise = rng.standard_normal((steps, count, 4))
    hit = visibility.in_view & (draw < detection_probability(visibility.visible_fraction, height, config))
    noisy = reported + noise * pixel_noise_std(height, config)[..., None]
    noisy = np.concatenate([np.minimum(noisy[..., :2], noisy[..., 2:]), np.maximum(noisy[..., :2], noisy[..., 2:])],
                           axis=-1)
    step_idx, person_idx = np.nonzero(hit)
    embedding = None
    if appearance is not None:
        dim = appearance.shape[-1]
        hidden = 1.0 - visibility.visible_fraction[step_idx, person_idx]
        std = config.appearance_noise + config.appearance_noise_hidden * hidden
        jitter = rng.standard_normal((steps, count, dim))[step_idx, person_idx] / np.sqrt(dim)
        embedding = unit(appearance[step_idx, person_idx] + std[:, None] * jitter)
    true = Detections(step_idx, person_idx, noisy[step_idx, person_idx], visibility.visible_area[step_idx, person_idx],
                      embedding)
    dim = None if appearance is None else appearance.shape[-1]
    fake = false_positives(steps, camera, position, heading, config, rng, dim)
    return merge(true, fake)


def perfect_detections(visibility: Visibility, boxes: ImageBoxes | None,
                       appearance: np.ndarray | None = None) -> Detections:
    """The detector switched off: every person in view, full-body box and identity without noise."""
    step_idx, person_idx = np.nonzero(visibility.in_view)
    if boxes is None:
        box = np.full((len(step_idx), 4), np.nan)
    else:
        box = boxes.box[step_idx, person_idx]
    embedding = None if appearance is None else appearance[step_idx, person_idx]
    return Detections(step_idx, person_idx, box, visibility.visible_area[step_idx, person_idx], embedding)


def false_positives(steps: int, camera: Camera, position: np.ndarray, heading: np.ndarray,
                    config: DetectorConfig, rng: np.random.Generator, dim: int | None = None) -> Detections:
    """Boxes of a nominal person at a random ground spot ahead, Poisson many per step."""
    per_step = rng.poisson(config.false_positive_rate, steps) if config.false_positive_rate > 0 else np.zeros(steps, int)
    present = np.isfinite(position[:, 0])
    per_step = np.where(present, per_step, 0)
    step_idx = np.repeat(np.arange(steps), per_step)
    total = len(step_idx)
    low, high = config.false_positive_range
    distance = rng.uniform(low, high, total)
    half = 0.9 * camera.hfov / 2.0
    bearing = rng.uniform(-half, half, total)
    share = rng.uniform(0.3, 1.0, total)
    embedding = None if dim is None else unit(rng.standard_normal((total, dim)))
    if total == 0:
        return Detections(step_idx, np.zeros(0, int), np.zeros((0, 4)), np.zeros(0), embedding)
    angle = heading[step_idx] - bearing  # camera x points right, i.e. clockwise from the heading
    spot = position[step_idx] + distance[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    fake = person_boxes(spot[:, None, :], np.array([0.25]), np.array([1.7]), position[step_idx],
                        heading[step_idx], camera)
    box = fake.box[:, 0]
    area = share * (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])
    keep = np.isfinite(box).all(axis=1)
    return Detections(step_idx[keep], np.full(int(keep.sum()), -1), box[keep], area[keep],
                      None if embedding is None else embedding[keep])


def merge(first: Detections, second: Detections) -> Detections:
    """Both sets of detections, sorted by step (stable, so `first` comes first within a step)."""
    step = np.concatenate([first.step, second.step])
    order = np.argsort(step, kind="stable")
    return Detections(
        step=step[order],
        person=np.concatenate([first.person, second.person])[order],
        box=np.concatenate([first.box, second.box])[order],
        visible_area=np.concatenate([first.visible_area, second.visible_area])[order],
        embedding=None if first.embedding is None or second.embedding is None
        else np.concatenate([first.embedding, second.embedding])[order],
    )

