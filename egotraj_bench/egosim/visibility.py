"""Who the camera sees: field of view, range, image borders and occlusion by nearer people.

Occlusion uses a raster of sample points over each person's full-body box. A sample is
visible when it lies inside the image and inside no box of a nearer person. Per person and
step this gives the visible fraction, the visible pixel area and the bounding box of the
visible samples. That last box is what a detector reports, so a person whose legs are
hidden gets a box whose bottom sits too high, and back-projects too far away.

The coverage test is separable: a sample (column c, row r) of person i is hidden by j when
column c lies in j's x-range, row r in j's y-range and j is nearer. Summing over j is then
a batched matrix product, done for all people of many steps at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from egotraj_bench.egosim.camera import ImageBoxes

# Work arrays of at most this many elements per chunk of steps.
_CHUNK_ELEMENTS = 4_000_000


@dataclass(frozen=True)
class VisibilityConfig:
    """Range limit, raster size and the share of hidden body that counts as 'occluded'."""

    max_range: float = 12.0  # metres: nobody farther is detected
    columns: int = 8  # raster cells across a body's image box ...
    rows: int = 16  # ... and down it, for the visible fraction
    occluded_threshold: float = 0.5  # hidden share of the body above which a step is 'occluded'
    occluder_scale: float = 1.0  # width of the box a nearer person (or obstacle) hides, relative (0: nobody hides anybody)


@dataclass(frozen=True, eq=False)
class Visibility:
    """Per step and person: in view or not, and how much of the body is visible."""

    in_view: np.ndarray  # [T, P] bool: ahead, within range, box centre inside the image width
    visible_fraction: np.ndarray  # [T, P] share of the full box inside the image and unhidden
    occluded_fraction: np.ndarray  # [T, P] share of the in-image part hidden by nearer people
    visible_area: np.ndarray  # [T, P] visible pixels
    visible_box: np.ndarray  # [T, P, 4] box of the visible samples, clipped to the image; NaN if none
    occluded: np.ndarray  # [T, P] bool: in view but more hidden than `occluded_threshold`


def compute_visibility(boxes: ImageBoxes, width: int, height: int, config: VisibilityConfig,
                       occluders: ImageBoxes | None = None) -> Visibility:
    """Visibility of every person at every step from their full-body boxes.

    `occluders` (static obstacles) hide people but are not reported themselves.
    """
    count = boxes.imageable.shape[1]
    if occluders is not None and occluders.box.shape[1]:
        boxes = ImageBoxes(
            box=np.concatenate([boxes.box, occluders.box], axis=1),
            imageable=np.concatenate([boxes.imageable, occluders.imageable], axis=1),
            distance=np.concatenate([boxes.distance, occluders.distance], axis=1),
            bearing=np.concatenate([boxes.bearing, occluders.bearing], axis=1),
        )
    steps, total = boxes.imageable.shape
    box = boxes.box
    with np.errstate(invalid="ignore"):
        centre_x = 0.5 * (box[..., 0] + box[..., 2])
        overlaps = (box[..., 2] > 0) & (box[..., 0] < width) & (box[..., 3] > 0) & (box[..., 1] < height)
        in_range = boxes.distance <= config.max_range
    candidate = boxes.imageable & overlaps
    in_view = (candidate & in_range & (centre_x >= 0) & (centre_x <= width))[:, :count]

    fraction = np.zeros((steps, total))
    occluded = np.zeros((steps, total))
    area = np.zeros((steps, total))
    visible_box = np.full((steps, total, 4), np.nan)
    # Compact each step to its candidates (the only possible occluders and occludees).
    order = np.argsort(~candidate, axis=1, kind="stable")
    width_q = int(candidate.sum(axis=1).max(initial=0))
    if width_q == 0:
        return _finish(in_view, fraction[:, :count], occluded[:, :count], area[:, :count],
                       visible_box[:, :count], config)
    order = order[:, :width_q]
    taken = np.take_along_axis(candidate, order, axis=1)
    q_box = np.take_along_axis(box, order[..., None], axis=1)
    q_depth = np.take_along_axis(boxes.distance, order, axis=1)
    per_step = width_q * width_q * (config.columns + config.rows) + width_q * config.columns * config.rows
    chunk = max(1, _CHUNK_ELEMENTS // max(per_step, 1))
    for start in range(0, steps, chunk):
        part = slice(start, min(start + chunk, steps))
        f, o, a, vb = _raster(q_box[part], q_depth[part], taken[part], width, height, config)
        rows = np.arange(part.start, part.stop)[:, None]
        cols = order[part]
        mask = taken[part]
        # `order` is a permutation per step, so slots of non-candidates just get zeros.
        fraction[rows, cols] = np.where(mask, f, 0.0)
        occluded[rows, cols] = np.where(mask, o, 0.0)
        area[rows, cols] = np.where(mask, a, 0.0)
        visible_box[rows, cols] = np.where(mask[..., None], vb, np.nan)
    return _finish(in_view, fraction[:, :count], occluded[:, :count], area[:, :count],
                   visible_box[:, :count], config)


def _finish(in_view, fraction, occluded, area, visible_box, config: VisibilityConfig) -> Visibility:
    return Visibility(in_view, fraction, occluded, area, visible_box,
                      occluded=in_view & (occluded > config.occluded_threshold))


def _raster(box: np.ndarray, depth: np.ndarray, valid: np.ndarray, width: int, height: int,
            config: VisibilityConfig) -> tuple[np.ndarray, ...]:
    """Raster visibility for boxes [F, Q, 4] with depths [F, Q] and a validity mask [F, Q]."""
    nc, nr = config.columns, config.rows
    box = np.where(valid[..., None], box, 0.0)
    x0, y0, x1, y1 = (box[..., k] for k in range(4))
    w, h = x1 - x0, y1 - y0
    col_pos = x0[..., None] + w[..., None] * ((np.arange(nc) + 0.5) / nc)  # [F, Q, C]
    row_pos = y0[..., None] + h[..., None] * ((np.arange(nr) + 0.5) / nr)  # [F, Q, R]
    nearer = valid[:, None, :] & (depth[:, None, :] < depth[:, :, None])  # [F, i, j]
    hide_x0, hide_x1 = x0, x1
    if config.occluder_scale != 1.0:  # a severity sweep: occluders narrower or wider about their centre
        half, centre = 0.5 * config.occluder_scale * w, 0.5 * (x0 + x1)
        hide_x0, hide_x1 = centre - half, centre + half
        nearer = nearer & (config.occluder_scale > 0)
    # inside_x[f, i, c, j]: column c of person i lies in j's x-range (j nearer than i).
    inside_x = (col_pos[..., None] >= hide_x0[:, None, None, :]) & (col_pos[..., None] <= hide_x1[:, None, None, :])
    inside_x &= nearer[:, :, None, :]
    # inside_y[f, i, j, r]: row r of person i lies in j's y-range.
    inside_y = (row_pos[:, :, None, :] >= y0[:, None, :, None]) & (row_pos[:, :, None, :] <= y1[:, None, :, None])
    covered = np.matmul(inside_x.astype(np.float32), inside_y.astype(np.float32)) > 0.5  # [F, Q, C, R]
    col_in = (col_pos >= 0) & (col_pos < width)
    row_in = (row_pos >= 0) & (row_pos < height)
    in_image = col_in[..., :, None] & row_in[..., None, :]
    visible = in_image & ~covered
    samples = nc * nr
    fraction = visible.sum(axis=(-2, -1)) / samples
    inside = in_image.sum(axis=(-2, -1))
    occluded = np.where(inside > 0, (in_image & covered).sum(axis=(-2, -1)) / np.maximum(inside, 1), 0.0)
    area = fraction * np.abs(w * h)
    visible_box = _visible_extent(visible, x0, y0, w, h, width, height)
    return fraction, occluded, area, visible_box


def _visible_extent(visible: np.ndarray, x0, y0, w, h, width: int, height: int) -> np.ndarray:
    """Bounding box [F, Q, 4] of the visible samples (cell edges), clipped to the image."""
    nc, nr = visible.shape[-2:]
    cols = visible.any(axis=-1)  # [F, Q, C]
    rows = visible.any(axis=-2)  # [F, Q, R]
    seen = cols.any(axis=-1)
    first_c = np.argmax(cols, axis=-1)
    last_c = nc - 1 - np.argmax(cols[..., ::-1], axis=-1)
    first_r = np.argmax(rows, axis=-1)
    last_r = nr - 1 - np.argmax(rows[..., ::-1], axis=-1)
    out = np.stack([
        np.clip(x0 + w * first_c / nc, 0, width), np.clip(y0 + h * first_r / nr, 0, height),
        np.clip(x0 + w * (last_c + 1) / nc, 0, width), np.clip(y0 + h * (last_r + 1) / nr, 0, height),
    ], axis=-1)
    return np.where(seen[..., None], out, np.nan)


def everyone_visible(present: np.ndarray) -> Visibility:
    """The visibility stage switched off: every present person fully visible, nobody hidden."""
    steps, count = present.shape
    return Visibility(
        in_view=present.copy(), visible_fraction=present.astype(np.float64),
        occluded_fraction=np.zeros((steps, count)), visible_area=np.where(present, np.inf, 0.0),
        visible_box=np.full((steps, count, 4), np.nan), occluded=np.zeros((steps, count), dtype=bool),
    )
