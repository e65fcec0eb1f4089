"""RGB-D frames on the wire: colour as JPEG, depth as 16-bit PNG, both through OpenCV.

    frame = encode_rgbd(rgbd, frame_id=7, stamp=time.time())     # the simulator (or a driver)
    color, depth = decode_rgbd(frame)                             # perception

`encode_rgbd` takes anything shaped like `services.sim.RGBD`: `color` (H, W, 3) uint8 **RGB**,
`depth` (H, W) float metres with 0 = no return, `intrinsics` (fx, fy, cx, cy), `camera_to_base`
(4, 4) and `robot_pose` (x, y, yaw). OpenCV's codecs speak BGR, so the channels are swapped here in
both directions; callers only ever see RGB.

Depth is stored as uint16 in units of `depth_scale` metres (1 mm by default: 0..65.535 m). Values
are rounded to the nearest unit, so a round trip is exact to half a unit; 0, negative and
non-finite depths become 0 (no return), and depths beyond the range saturate at 65535 units.
This module needs only numpy and cv2, so every service can import it.
"""

from __future__ import annotations

import cv2
import numpy as np

from shared import messages

JPEG_QUALITY = 90
PNG_COMPRESSION = 1  # zlib level: 1 is ~as small as 9 on rendered depth and several times faster
DEPTH_SCALE = 0.001  # metres per depth unit
# The most pixels a frame may have. RGB-D cameras top out near 4096 x 3072 (Azure Kinect colour), so
# this leaves margin; decoding takes ~12 bytes a pixel (BGR + RGB, uint16 + float32 depth), ~200 MB
# here, where a 1 MB JPEG of 8000 x 8000 made perception take 3.5 GB and 16000 x 16000 stalled it 12 s.
MAX_PIXELS = 4096 * 4096
# How far into an image its size is looked for: encoders write it in the first few hundred bytes, after
# any EXIF thumbnail and ICC profile; an image whose size is not there is refused rather than decoded blind.
HEADER_BYTES = 1 << 20


class ImageTooLarge(ValueError):
    """A frame, or an image in it, with more than MAX_PIXELS pixels: refused before decoding."""


def encode_color(color_rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes."""
    color_rgb = np.asarray(color_rgb)
    if color_rgb.ndim != 3 or color_rgb.shape[2] != 3 or color_rgb.dtype != np.uint8:
        raise ValueError(f"colour must be (H, W, 3) uint8, got {color_rgb.shape} {color_rgb.dtype}")
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(color_rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def encode_depth(depth_m: np.ndarray, depth_scale: float = DEPTH_SCALE) -> bytes:
    """(H, W) float metres (0 = no return) -> 16-bit PNG bytes in units of `depth_scale`."""
    depth_m = np.asarray(depth_m, np.float64)
    if depth_m.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth_m.shape}")
    units = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m / depth_scale, 0.0)
    units = np.clip(np.rint(units), 0, np.iinfo(np.uint16).max).astype(np.uint16)
    ok, buf = cv2.imencode(".png", units, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def decode_color(jpeg: bytes) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB. Raises ValueError on bytes that are not an image."""
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR) if len(jpeg) else None
    if bgr is None:
        raise ValueError("colour image does not decode")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def decode_depth(png: bytes, depth_scale: float = DEPTH_SCALE) -> np.ndarray:
    """16-bit PNG bytes -> (H, W) float32 metres (0 = no return). Raises ValueError if not one."""
    units = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED) if len(png) else None
    if units is None or units.ndim != 2 or units.dtype != np.uint16:
        raise ValueError("depth image does not decode to a single-channel 16-bit image")
    return units.astype(np.float32) * np.float32(depth_scale)


def encode_rgbd(rgbd, frame_id: int, stamp: float, *, quality: int = JPEG_QUALITY,
                depth_scale: float = DEPTH_SCALE) -> messages.RGBDFrame:
    """A simulator RGBD (or anything with the same fields) -> the RGBDFrame wire record."""
    h, w = rgbd.color.shape[:2]
    if rgbd.depth.shape != (h, w):
        raise ValueError(f"depth {rgbd.depth.shape} does not match colour {(h, w)}")
    fx, fy, cx, cy = (float(v) for v in rgbd.intrinsics)
    return messages.RGBDFrame(
        frame_id=int(frame_id), width=int(w), height=int(h), fx=fx, fy=fy, cx=cx, cy=cy,
        color_jpeg=encode_color(rgbd.color, quality), depth_png=encode_depth(rgbd.depth, depth_scale),
        camera_to_base=np.asarray(rgbd.camera_to_base, np.float64).reshape(4, 4),
        base_pose=[float(v) for v in rgbd.robot_pose], depth_scale=float(depth_scale), stamp=float(stamp))


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def declared_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) a PNG or JPEG says it has, from its header, without decoding it (None: not
    found). A few hundred kB of PNG can decode to gigabytes: check the size first."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
        return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(data) and data[i] == 0xFF:
        marker = data[i + 1]
        if marker in _JPEG_SOF:  # start of frame: length, precision, height, width
            return int.from_bytes(data[i + 5:i + 7], "big"), int.from_bytes(data[i + 7:i + 9], "big")
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        i += 2 + int.from_bytes(data[i + 2:i + 4], "big")  # any other segment: skip it by its length
    return None


def decode_rgbd(frame: messages.RGBDFrame) -> tuple[np.ndarray, np.ndarray]:
    """An RGBDFrame -> (colour (H, W, 3) uint8 RGB, depth (H, W) float32 metres, 0 = no return).

    Raises ImageTooLarge when the frame or an image header says more than MAX_PIXELS pixels, and
    ValueError when an image has no JPEG/PNG size in its header, does not decode, or its size is not
    the frame's width x height (checked on the headers before decoding, and again after).
    """
    want = (frame.height, frame.width)
    if frame.width * frame.height > MAX_PIXELS:
        raise ImageTooLarge(f"the frame says {frame.width} x {frame.height} pixels, more than {MAX_PIXELS}")
    for name, data in (("colour", frame.color_jpeg), ("depth", frame.depth_png)):
        size = declared_size(bytes(data[:HEADER_BYTES]))
        if size is None:
            raise ValueError(f"the {name} image has no JPEG or PNG size in its first {HEADER_BYTES} bytes")
        if size[0] * size[1] > MAX_PIXELS:
            raise ImageTooLarge(f"the {name} image says {size[1]} x {size[0]} pixels, more than {MAX_PIXELS}")
        if size != want:
            raise ValueError(f"the {name} image is {size}, the frame says {want}")
    color = decode_color(frame.color_jpeg)
    depth = decode_depth(frame.depth_png, frame.depth_scale)
    if color.shape[:2] != want or depth.shape != want:
        raise ValueError(f"images are {color.shape[:2]} / {depth.shape}, the frame says {want}")
    return color, depth
