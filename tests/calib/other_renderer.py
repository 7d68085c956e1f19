"""A prism video made the way spfinger's renderer does not make them, for the tracker's
tests: the face supersampled ×8 as a polygon (not drawn analytically), optics blur,
optional display gamma, a cast shadow, a vignetted and textured background, clutter away
from the path, a bar passing over the prism, a dark link touching it; written losslessly
(FFV1) or by a real H.264 encoder (ffmpeg's libx264 from imageio-ffmpeg). The truth is
the path in mm, followed perfectly at the paper's speed, so the truth's metrics are zero
and what ``track`` + ``score`` report is the tracker's own error."""

from __future__ import annotations

import math
import subprocess
from dataclasses import dataclass, field

import numpy as np

PX_PER_MM = 10.0
SIDE_MM = 3.0          # the paper's prism
#: mm/s: not the paper's 10, so that the path's end falls between two frames, as it does on
#: a real run (at 10 mm/s the 80 mm square ends exactly on a frame)
SPEED = 9.7
FPS = 30.0
REST = 15              # frames at rest at each end


@dataclass
class Look:
    """What the video looks like (all off: a clean lossless video)."""

    gamma: float = 1.0            # display gamma applied to linear intensities
    shadow_px: tuple[float, float] | None = None   # the cast shadow's offset
    shadow_depth: float = 0.35
    vignette: float = 0.0         # brightness lost at the corners, fraction
    texture: float = 0.0          # grey levels of low-frequency background texture
    clutter: int = 0              # dark shapes placed away from the path
    occlude: range | None = None  # frames a bar covers the prism
    occluder_grey: float = 45.0   # the bar's grey (a light one: a white cable, a hand)
    distractor_px: tuple[float, float] | None = None  # a dark square 85 % the prism's side
    link_px: float = 0.0          # a dark link touching the prism's right side, length
    turn_deg: float = 20.0        # the prism's turn over the path (flexion: the distal link)
    blur_px: float = 0.8
    noise: float = 2.0
    crf: int | None = None        # H.264 at this crf (None: lossless FFV1)
    seed: int = 0
    extra: dict = field(default_factory=dict)


def square_mm() -> np.ndarray:
    """(F, 2) the tip on a 20 mm square (u right, v up, mm), REST frames at each end."""
    from spfinger.planners.paths import paper_path

    path = paper_path("square", "flexion")
    n = int(math.floor(path.length / SPEED * FPS)) + 1      # the frames until the end
    pts = path.point_at(np.arange(n + 1) * SPEED / FPS)     # and the first one after it
    from spfinger.planners.paths import PLANES

    eu, ev, _ = PLANES["flexion"]
    uv = np.column_stack([(pts - pts[0]) @ eu, (pts - pts[0]) @ ev])
    return np.vstack([np.repeat(uv[:1], REST, 0), uv, np.repeat(uv[-1:], REST - 1, 0)])


def render(path, look: Look) -> dict:
    """Write the video; return the truth: ``px`` (F, 2) of the left edge's middle and of
    the centre, the rest and moving frames."""
    import cv2

    rng = np.random.default_rng(look.seed)
    uv = square_mm()
    n = len(uv)
    w, h = 400, 400
    centre = np.column_stack([80 + PX_PER_MM * uv[:, 0], 320 - PX_PER_MM * uv[:, 1]])
    # the prism turns with the distal link as the tip runs the path (still at rest)
    s = np.clip((np.arange(n) - REST) / (n - 2 * REST), 0, 1)
    turn = np.radians(look.turn_deg) * np.sin(math.pi * s)
    side = SIDE_MM * PX_PER_MM
    # the left edge's middle: half a side from the centre along the turned −u axis
    left = centre + np.column_stack([-np.cos(turn), np.sin(turn)]) * side / 2
    yy, xx = np.mgrid[0:h, 0:w]
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    base = 210.0 * (1 - look.vignette * r2)
    if look.texture:
        tex = cv2.GaussianBlur(rng.normal(0, 1, (h, w)), (0, 0), 6)
        base = base + look.texture * tex / tex.std()
    for _ in range(look.clutter):
        # dark marks well away from the square the tip runs on (80..280, 120..320)
        while True:
            cx, cy = rng.uniform(10, w - 10), rng.uniform(10, h - 10)
            if not (40 < cx < 320 and 80 < cy < 360):
                break
        rad = rng.uniform(6, 25)
        cv2.circle(base, (int(cx), int(cy)), int(rad), float(rng.uniform(30, 90)), -1)
    if look.distractor_px is not None:
        d = np.array(look.distractor_px)
        half = 0.85 * SIDE_MM * PX_PER_MM / 2     # smaller: the seed is the prism
        cv2.rectangle(base, tuple(int(x) for x in d - half), tuple(int(x) for x in d + half),
                      40.0, -1)
    ss = 16
    frames = []
    for i in range(n):
        lin = base.copy() / 255.0
        # the prism (and its shadow, and a link) as polygons drawn ×16 on a patch around
        # the prism, then averaged down (vertices at 1/16 of those pixels; fillPoly fills
        # the pixels its edges touch, so the polygon is pulled in by half a pixel of them)
        c, t = centre[i], turn[i]
        rot = np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])
        sq = (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * side / 2) @ rot.T
        px0, py0 = int(c[0]) - 60, int(c[1]) - 60

        def mask(poly: np.ndarray, px0: int = px0, py0: int = py0) -> np.ndarray:
            mid = poly.mean(axis=0)
            rad = np.linalg.norm(poly - mid, axis=1)[:, None]
            poly = mid + (poly - mid) * (1 - 0.5 / ss / rad * math.sqrt(2))
            m = np.zeros((120 * ss, 120 * ss), np.uint8)
            q = ((poly - [px0, py0] + 0.5) * ss - 0.5) * 16
            cv2.fillPoly(m, [np.round(q).astype(np.int32)], 255, shift=4)
            out = np.zeros((h, w))
            out[py0:py0 + 120, px0:px0 + 120] = cv2.resize(
                m, (120, 120), interpolation=cv2.INTER_AREA) / 255.0
            return out

        if look.shadow_px is not None:
            sh = cv2.GaussianBlur(mask(c + sq + np.array(look.shadow_px)), (0, 0), 3)
            lin *= 1 - look.shadow_depth * sh
        prism = mask(c + sq)
        lin = lin * (1 - prism) + (40 / 255.0) * prism
        if look.link_px:
            bar = np.array([[0, -4], [look.link_px, -4], [look.link_px, 4], [0, 4]]) @ rot.T
            lk = mask(c + np.array([side / 2 * math.cos(t), -side / 2 * math.sin(t)]) + bar)
            lin = lin * (1 - lk) + (50 / 255.0) * lk
        if look.occlude is not None and i in look.occlude:
            cv2.rectangle(lin, (int(c[0]) - 40, int(c[1]) - 8), (int(c[0]) + 40,
                          int(c[1]) + 8), look.occluder_grey / 255.0, -1)
        lin = cv2.GaussianBlur(lin, (0, 0), look.blur_px)
        img = 255.0 * np.clip(lin, 0, 1) ** (1.0 / look.gamma)
        img = img + rng.normal(0, look.noise, img.shape)
        frames.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
    _write(path, frames, look.crf)
    # REST frames at rest at the end: the first frame after the path's end, at the end,
    # and REST − 1 more
    return {"left_px": left, "centre_px": centre, "rest": (REST, REST),
            "moving": n - 2 * REST}


def _write(path, frames: list[np.ndarray], crf: int | None) -> None:
    import cv2

    h, w = frames[0].shape
    if crf is None:
        vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (w, h))
        for f in frames:
            vw.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
        vw.release()
        return
    import imageio_ffmpeg

    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-f", "rawvideo",
           "-pix_fmt", "gray", "-s", f"{w}x{h}", "-r", f"{FPS:g}", "-i", "-",
           "-c:v", "libx264", "-crf", str(crf), "-pix_fmt", "yuv420p", str(path)]
    subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames), check=True)
