"""What both backends share: line topology, colours, cameras and the time stamp.

Every backend draws the same things from the same data: for each drawn vehicle its
points ``(n_points, 3)`` in the order of :mod:`taichi_vehicle.model.build` (wheel w's rim
points ``w*n_rim + r``, then the body's 8 axle ends ``4*n_rim + 2*w (+1)``), joined by

- rims: consecutive rim points of each wheel, a closed loop (red in the paper's figure 1),
- spokes: the springs, rim point to axle end (blue),
- body: each wheel's axle and the rectangle joining the four inner axle ends (black); a
  vehicle of several bodies: a ring a body through its wheels' inner axle ends and its
  joints' points (drawn after the model's points), so a hitch or a pin shows where the rings
  meet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SKY = (0.86, 0.91, 0.97)
RIM = (0.85, 0.05, 0.05)
SPOKE = (0.10, 0.25, 0.90)
BODY = (0.0, 0.0, 0.0)
GROUND_LOW = (0.28, 0.52, 0.26)    # ground colour at its lowest drawn point ...
GROUND_HIGH = (0.72, 0.74, 0.46)   # ... and at its highest; green stays the largest channel
GRID = (0.20, 0.36, 0.18)          # 1 m grid lines drawn on the ground
FOV = 45.0                          # vertical field of view, degrees
VIEW_DIR = np.array([-0.35, -1.0, 0.45]) / np.linalg.norm([-0.35, -1.0, 0.45])  # target -> eye
# for vehicles spread wider in y than in x (the lanes of a sweep): from behind and above, so
# that the lanes run across the frame and progress along x reads as distance
WIDE_VIEW_DIR = np.array([-1.0, -0.5, 0.9]) / np.linalg.norm([-1.0, -0.5, 0.9])
LIGHT_DIR = np.array([-0.3, -0.5, 0.8]) / np.linalg.norm([-0.3, -0.5, 0.8])     # towards the light


@dataclass(frozen=True)
class Topology:
    """Index pairs (into one vehicle's points) of the three kinds of lines, for W wheels of
    n_rim rim points (the point order of :mod:`taichi_vehicle.model.build`)."""

    n_rim: int
    n_points: int
    rims: np.ndarray     # (W*n_rim, 2)
    spokes: np.ndarray   # (n_springs, 2)
    body: np.ndarray     # (2W, 2): each axle, and the frame through the inner axle ends

    @classmethod
    def build(cls, n_rim: int, springs: np.ndarray | None = None, n_wheels: int = 4,
              centres: np.ndarray | None = None, body_lines: np.ndarray | None = None) -> "Topology":
        """``centres``: (W, 2+) body-frame wheel centres (default: the paper's car's corners,
        front right, front left, rear right, rear left); the frame joins the wheels' inner
        axle ends in order around the vehicle. ``body_lines``: the body's lines as a vehicle
        of several bodies gives them (``Batch.body_lines``: each body's ring through its
        wheels' inner axle ends and its joints' points, drawn after the model's points)."""
        n_rim, W = int(n_rim), int(n_wheels)
        w, r = np.meshgrid(np.arange(W), np.arange(n_rim), indexing="ij")
        rims = np.stack([w * n_rim + r, w * n_rim + (r + 1) % n_rim], axis=-1).reshape(-1, 2)
        a = W * n_rim
        if springs is None:
            ws, rs, side = np.meshgrid(np.arange(W), np.arange(n_rim), np.arange(2), indexing="ij")
            springs = np.stack([(ws * n_rim + rs).ravel(), (a + 2 * ws + side).ravel()], axis=1)
        if centres is None:
            centres = np.array([[1, -1], [1, 1], [-1, -1], [-1, 1]], dtype=float)[:W]
        c = np.asarray(centres, dtype=float)[:, :2]
        # end 2w is at y - half_axle: the inner end of a right wheel (y < 0) is 2w + 1
        inner = [a + 2 * k + (1 if c[k, 1] < 0 else 0) for k in range(W)]
        ring = np.argsort(np.arctan2(c[:, 1] - c[:, 1].mean(), c[:, 0] - c[:, 0].mean()), kind="stable")
        axles = [(a + 2 * k, a + 2 * k + 1) for k in range(W)]
        frame = [(inner[ring[i]], inner[ring[(i + 1) % W]]) for i in range(W)] if W > 1 else []
        body = np.array(axles + frame, dtype=np.int64)
        n = a + 2 * W
        if body_lines is not None:
            body = np.asarray(body_lines, dtype=np.int64)
            n = max(n, int(body.max()) + 1)
        return cls(n_rim, n, rims.astype(np.int64), np.asarray(springs, dtype=np.int64), body)

    @classmethod
    def of_batch(cls, batch) -> "Topology":
        """The lines of a :class:`~taichi_vehicle.model.build.Batch`'s vehicles."""
        return cls.build(batch.n_rim, batch.springs(), batch.n_wheels, batch.kingpin[0], batch.body_lines())


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x720"`` -> (1280, 720)."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"size {text!r}: expected WIDTHxHEIGHT, e.g. 1280x720") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise ValueError(f"size {text!r}: width and height must be 16..8192")
    return w, h


def vehicle_colors(n: int, values=None) -> np.ndarray:
    """(n, 3) colours: the paper's red for one vehicle, else one per vehicle (tab10 for up to
    10, a rainbow beyond) or, given ``values``, viridis from the smallest to the largest."""
    from matplotlib import colormaps

    if values is not None:
        v = np.asarray(values, dtype=float)
        lo, hi = np.nanmin(v), np.nanmax(v)
        s = (v - lo) / (hi - lo) if hi > lo else np.full(n, 0.5)
        return colormaps["viridis"](0.05 + 0.9 * s)[:, :3]
    if n == 1:
        return np.array([RIM])
    if n <= 10:
        return colormaps["tab10"](np.arange(n))[:, :3]
    return colormaps["turbo"](np.linspace(0.05, 0.95, n))[:, :3]


def line_colors(colors: np.ndarray) -> dict:
    """Per-vehicle colours of rims, spokes and body: the paper's for one red vehicle,
    for several the vehicle's colour on the rims and a lighter one on the spokes."""
    colors = np.asarray(colors, dtype=float)
    if len(colors) == 1 and np.allclose(colors[0], RIM):
        spokes = np.array([SPOKE])
    else:
        spokes = 0.55 * colors + 0.45
    return {"rims": colors, "spokes": spokes, "body": np.zeros_like(colors) + BODY}


def valid_vehicles(points: np.ndarray) -> np.ndarray:
    """(B,) vehicles whose every point is finite (diverged vehicles are not drawn)."""
    return np.isfinite(points).all(axis=(1, 2))


@dataclass
class View:
    """A camera: eye, target, up, vertical field of view (degrees) and the half size of
    the region it frames around the target (the matplotlib backend's axes box)."""

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float
    half: np.ndarray   # (3,) half extent along x, y, z

    @property
    def elev_azim(self) -> tuple[float, float]:
        d = self.eye - self.target
        d = d / np.linalg.norm(d)
        elev = float(np.degrees(np.arcsin(np.clip(d[2], -1, 1))))
        if np.hypot(d[0], d[1]) < 1e-6:          # straight down: the up vector fixes the azimuth
            return elev, float(np.degrees(np.arctan2(self.up[1], self.up[0]))) - 180.0
        return elev, float(np.degrees(np.arctan2(d[1], d[0])))


def _bbox(points: np.ndarray):
    p = points.reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        return np.zeros(3) - 1.0, np.zeros(3) + 1.0
    return p.min(axis=0), p.max(axis=0)


PAD = np.array([2.5, 2.5, 0.5])   # room around the framed box, m
FILL = 0.85                        # the framed box's share of the frame


def fit_distance(direction, up, half, tan_v: float, aspect: float) -> float:
    """Distance from the box's centre along ``direction`` at which every corner of the box
    of half sizes ``half`` lies within FILL of the frame (vertical half-angle tan ``tan_v``)."""
    fwd = -direction / np.linalg.norm(direction)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    upv = np.cross(right, fwd)
    corners = np.array(np.meshgrid(*[(-h, h) for h in half], indexing="ij")).reshape(3, -1).T
    depth_off = corners @ direction            # depth = d - corner . direction
    need_x = np.abs(corners @ right) / (FILL * tan_v * aspect) + depth_off
    need_y = np.abs(corners @ upv) / (FILL * tan_v) + depth_off
    return float(max(need_x.max(), need_y.max(), 1.0))


def make_view(mode: str, points: np.ndarray, aspect: float, region=None) -> View:
    """The camera for ``mode``: ``follow`` frames the drawn vehicles now (``points``
    (B, n, 3)), ``fixed`` frames ``region`` (lo, hi) (the whole run; defaults to the points),
    ``top`` looks straight down on the drawn vehicles now."""
    if mode == "fixed" and region is not None:
        lo, hi = (np.asarray(v, dtype=float) for v in region)
    else:
        lo, hi = _bbox(points)
    target = 0.5 * (lo + hi)
    half = np.maximum(0.5 * (hi - lo), 1.0)
    t = np.tan(np.radians(FOV) / 2)
    if mode == "top":
        r = max(half[1], half[0] / aspect, 2.5) * 1.25
        eye = target + np.array([0.0, 0.0, half[2] + r / t])
        up = np.array([0.0, 1.0, 0.0])
        half = np.array([r * aspect, r, max(half[2], r * 0.5)])
    else:
        direction = VIEW_DIR if half[1] <= 1.5 * half[0] else WIDE_VIEW_DIR
        up = np.array([0.0, 0.0, 1.0])
        eye = target + direction * fit_distance(direction, up, half + PAD, t, aspect)
        half = np.full(3, max(float(np.linalg.norm(half)), 3.0))
    return View(eye=eye, target=target, up=up, fov=FOV, half=half)


def stamp(img: np.ndarray, text: str, colorbar=None) -> np.ndarray:
    """Write ``text`` (the time stamp) in the top-left corner of ``img`` (H, W, 3) uint8, and
    optionally a colour bar ``(label, lo, hi)`` (viridis) in the top-right corner."""
    from PIL import Image, ImageDraw, ImageFont

    H, W = img.shape[:2]
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    size = max(10, H // 28)
    try:
        font = ImageFont.load_default(size=size)
    except (TypeError, OSError):       # Pillow without FreeType: the fixed bitmap font
        font = ImageFont.load_default()
    pad = max(3, H // 90)
    box = draw.textbbox((pad, pad), text, font=font)
    draw.rectangle((box[0] - pad // 2, box[1] - pad // 2, box[2] + pad // 2, box[3] + pad // 2),
                   fill=(255, 255, 255))
    draw.text((pad, pad), text, fill=(0, 0, 0), font=font)
    if colorbar is not None:
        from matplotlib import colormaps
        label, lo, hi = colorbar
        label = f"{label}: {lo:.3g} .. {hi:.3g}"
        tb = draw.textbbox((0, 0), label, font=font)
        bw, bh = max(tb[2] - tb[0], W // 8), max(6, H // 60)
        x0 = W - bw - pad
        draw.rectangle((x0 - pad // 2, pad // 2, W - pad // 2, 2 * pad + (tb[3] - tb[1]) + bh + pad // 2),
                       fill=(255, 255, 255))
        draw.text((x0, pad), label, fill=(0, 0, 0), font=font)
        ramp = (colormaps["viridis"](np.linspace(0.05, 0.95, bw))[:, :3] * 255).astype(np.uint8)
        pil.paste(Image.fromarray(np.repeat(ramp[None], bh, axis=0)), (x0, 2 * pad + (tb[3] - tb[1])))
    return np.asarray(pil)
