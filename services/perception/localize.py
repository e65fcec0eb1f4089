"""An instance mask + the depth image -> where the object is in the map, and how big.

    loc = localize(mask, depth, (fx, fy, cx, cy), frame.camera_to_base, frame.base_pose)
    loc.x, loc.y          # map frame (m)
    loc.size              # the object's horizontal extent (m), from the mask
    loc.range             # the robust depth used (m)
    loc.cut               # the mask reaches the side of the image: only part of the object is in view

The depth under a mask is noisy at its edges (mask pixels that fall on the background behind, or on
an occluder in front) and has holes (0 = no return). So the mask is eroded a little (if enough of it
is left), invalid depths are dropped and the depth taken is the **median** of what remains. The
pixel back-projected is the centroid of the mask pixels whose depth lies within `band` m of that
median, i.e. the visible surface of the object itself. The point seen is on the object's near
surface; its centre lies about half its depth further along the ray, so the point is pushed back by
`surface_offset * size` (half of a body's ~0.4 m thickness-to-width ratio for people; configurable).

Frames (REP 103/105): camera optical (z forward, x right, y down) --camera_to_base--> base_link
--base_pose (x, y, yaw)--> map.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# how far behind the visible surface an object's centre lies, as a fraction of its measured width
SURFACE_OFFSET = {"person": 0.35}
DEFAULT_SURFACE_OFFSET = 0.25
EDGE_PX = 1  # a mask this near the image's side is cut by it (a learnt mask may stop a pixel short)


@dataclass
class Localized:
    x: float
    y: float
    z: float  # height above the floor (map z) of the point used
    size: float  # horizontal extent (m)
    range: float  # the median depth (m)
    pixels: int  # valid depth pixels used
    camera_point: np.ndarray  # (3,) in the optical frame, before the surface offset
    cut: bool = False  # the mask reaches the image's left or right side: its centre is the visible part's

    @property
    def distance(self) -> float:
        """Metres from the camera to the point seen, leaving out its height in the image (along the
        floor for a level camera); `range` is along the optical axis, up to 13% shorter at the side
        of a 60 degree image."""
        return float(np.hypot(self.camera_point[0], self.camera_point[2]))


def pose_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 of base_link in the map for a planar pose."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = x, y
    return T


def camera_to_map(camera_to_base: np.ndarray, base_pose) -> np.ndarray:
    x, y, yaw = (float(v) for v in base_pose[:3])
    return pose_matrix(x, y, yaw) @ np.asarray(camera_to_base, np.float64).reshape(4, 4)


def backproject(u: float, v: float, z: float, intrinsics) -> np.ndarray:
    """Pixel (u, v) at depth z (along the optical axis) -> (3,) point in the optical frame."""
    fx, fy, cx, cy = intrinsics
    return np.array([(u - cx) * z / fx, (v - cy) * z / fy, z])


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return T[:3, :3] @ p + T[:3, 3]


_KERNEL = np.ones((3, 3), np.uint8)


def robust_depth(mask: np.ndarray, depth: np.ndarray, erode: int = 2, min_pixels: int = 10):
    """(median depth, the mask of pixels used) or None when too few valid depths lie under the mask."""
    m = np.asarray(mask, bool)
    if erode > 0:
        eroded = cv2.erode(m.astype(np.uint8), _KERNEL, iterations=erode).astype(bool)
        if eroded.sum() >= max(min_pixels, 0.25 * m.sum()):
            m = eroded
    valid = m & np.isfinite(depth) & (depth > 0)
    if valid.sum() < min_pixels:
        return None
    return float(np.median(depth[valid])), valid


def localize(mask: np.ndarray, depth: np.ndarray, intrinsics, camera_to_base: np.ndarray, base_pose,
             label: str = "", *, band: float = 0.4, erode: int = 2, min_pixels: int = 10,
             surface_offset: float | None = None) -> Localized | None:
    """Map-frame position and size of one instance; None if its depth cannot be trusted."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    if not (fx > 0 and fy > 0):
        raise ValueError(f"intrinsics fx={fx}, fy={fy}: must be positive")
    got = robust_depth(mask, depth, erode, min_pixels)
    if got is None:
        return None
    z, valid = got
    near = valid & (np.abs(depth - z) <= band)
    vs, us = np.nonzero(near if near.sum() >= min_pixels else valid)
    u, v = float(us.mean()), float(vs.mean())
    # size: the mask's horizontal extent (robust percentiles) at the object's depth
    u_lo, u_hi = np.percentile(us, [2, 98])
    size = float((u_hi - u_lo + 1) * z / fx)
    p_cam = backproject(u, v, z, (fx, fy, cx, cy))
    k = SURFACE_OFFSET.get(label, DEFAULT_SURFACE_OFFSET) if surface_offset is None else surface_offset
    ray = p_cam / np.linalg.norm(p_cam)
    p_obj = p_cam + ray * (k * size)
    p_map = transform(camera_to_map(camera_to_base, base_pose), p_obj)
    columns = np.flatnonzero(np.asarray(mask, bool).any(axis=0))
    cut = bool(columns[0] <= EDGE_PX or columns[-1] >= mask.shape[1] - 1 - EDGE_PX)
    return Localized(float(p_map[0]), float(p_map[1]), float(p_map[2]), size, z, int(len(us)), p_cam, cut)


def localize_box_mean(box, depth: np.ndarray, intrinsics, camera_to_base, base_pose) -> Localized | None:
    """The baseline the benchmark compares against: mean valid depth over the whole box, its centre."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    x0, y0, x1, y1 = (int(round(float(b))) for b in box)
    patch = depth[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)]
    vals = patch[np.isfinite(patch) & (patch > 0)]
    if vals.size == 0:
        return None
    z = float(vals.mean())
    u, v = (x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2
    p_cam = backproject(u, v, z, (fx, fy, cx, cy))
    p_map = transform(camera_to_map(camera_to_base, base_pose), p_cam)
    return Localized(float(p_map[0]), float(p_map[1]), float(p_map[2]), float((x1 - x0) * z / fx), z,
                     int(vals.size), p_cam)


def localize_mask_mean(mask: np.ndarray, depth: np.ndarray, intrinsics, camera_to_base, base_pose) -> Localized | None:
    """The paper's rule, a second baseline: mean depth over the whole mask, at the mask's centroid."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    valid = np.asarray(mask, bool) & np.isfinite(depth) & (depth > 0)
    if not valid.any():
        return None
    z = float(depth[valid].mean())
    vs, us = np.nonzero(mask)
    p_cam = backproject(float(us.mean()), float(vs.mean()), z, (fx, fy, cx, cy))
    p_map = transform(camera_to_map(camera_to_base, base_pose), p_cam)
    return Localized(float(p_map[0]), float(p_map[1]), float(p_map[2]), float((us.max() - us.min() + 1) * z / fx), z,
                     int(valid.sum()), p_cam)


SAME_OBJECT = 0.35  # m: two detections of one label placed nearer are one object (shoulder to shoulder, people are ~0.45 m apart)


def one_per_object(located: list, radius: float = SAME_OBJECT) -> list:
    """(detection, Localized) pairs with each object once: of two detections of one label placed
    within `radius` of each other, the more confident. The segmenter finds a person twice now and
    then (split by a table or a chair in front); two tracks would then follow one person."""
    kept: list = []
    for d, loc in sorted(located, key=lambda dl: -dl[0].score):
        if not any(k.label == d.label and np.hypot(kl.x - loc.x, kl.y - loc.y) < radius for k, kl in kept):
            kept.append((d, loc))
    return kept
