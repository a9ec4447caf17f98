"""Heightmap grounds: gridded heights, C1 bicubic Hermite interpolation (NumPy reference).

Grid convention: ``h[i, j]`` is the height at ``x = x0 + i*Lx/(nx-1)``,
``y = y0 + j*Ly/(ny-1)`` -- the FIRST array axis runs along x.

Interpolation: every node carries ``[h, dh/dx, dh/dy, d2h/dxdy]`` (:func:`node_data`;
derivatives by 5-point Fornberg finite differences, exact for polynomials of degree <= 4
along each axis). :func:`evaluate` is the bicubic Hermite patch of the cell holding the
point, so it reproduces any sum of (degree <= 3 in x) * (degree <= 3 in y) exactly and is
C1 across cell edges. It is the reference the Taichi kernel is checked against:

* ``u = (x - x0)/dx`` clamped to ``[0, nx-1]``; ``i = min(floor(u), nx-2)``; ``t = u - i``
  (likewise ``v, j, s`` along y);
* ``h = sum_{a,b in {0,1}} F phi_a(t) phi_b(s) + dx FX psi_a(t) phi_b(s)
  + dy FY phi_a(t) psi_b(s) + dx dy FXY psi_a(t) psi_b(s)`` at node ``(i+a, j+b)``, with
  ``phi0 = 2t^3-3t^2+1, phi1 = -2t^3+3t^2, psi0 = t^3-2t^2+t, psi1 = t^3-t^2``;
* ``hx = (d/dt)/dx``, ``hy = (d/ds)/dy`` of the same sum.

Off the grid the coordinate is clamped: the ground keeps the edge's height, constant
outward ("clamp to the edge height"), and the gradient component along a clamped axis is
zero (``hx = 0`` where ``u < 0`` or ``u > nx-1``, i.e. x < x0 or x > x0 + Lx; likewise hy).

PNG orientation: an image's first row is its top, i.e. the LARGEST y, and its columns run
along x; :func:`load_heightmap` converts with ``heights = img[::-1, :].T`` so that
``h[i, j]`` is pixel column i, row j counted from the bottom.

Several terrains are packed into one flat table for per-vehicle terrain in a batch
(:func:`pack_terrains`, :func:`evaluate_packed`).
"""

from __future__ import annotations

import math
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import memory as _memory
from ..errors import TerrainError, TerrainMemoryError

__all__ = ["TerrainError", "TerrainMemoryError", "Heightmap", "load_heightmap", "file_shape",
           "fd_weights", "node_data", "evaluate", "sample_function", "pack_terrains",
           "evaluate_packed"]

_MAX16 = 65535.0
_BAD_MODES = {"RGB": "an RGB image", "RGBA": "an RGBA image", "P": "a palette (mode P) image",
              "LA": "a greyscale image with alpha (mode LA)", "PA": "a palette image with alpha",
              "1": "a 1-bit (mode 1) image", "CMYK": "a CMYK image", "F": "a float (mode F) image"}




#: elements per temporary array of the blocked loops (node data, tile bounds, generators)
BLOCK = 1 << 16


def _pair(value, name, where, positive=False):
    """``value`` as a tuple of two finite floats (``> 0`` when ``positive``), else TerrainError."""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TerrainError(f"{where}: {name} must be two numbers, got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)) or (positive and (a <= 0 or b <= 0)):
        rule = "positive finite" if positive else "finite"
        raise TerrainError(f"{where}: {name} must be two {rule} numbers, got {value!r}")
    return (a, b)


def _check_shape(shape, where):
    """Raise TerrainError unless ``shape`` is that of a 2-D grid of >= 2x2 values."""
    shape = tuple(int(n) for n in shape)
    if len(shape) != 2:
        raise TerrainError(f"{where}: heights must be a 2-D array, got {len(shape)}-D "
                           f"(shape {shape})")
    if min(shape) < 2:
        raise TerrainError(f"{where}: heights need at least 2 points along each axis, "
                           f"got shape {shape}")


def _check_finite(arr, where, what="heights"):
    """Raise TerrainError unless every value of ``arr`` is finite."""
    if np.isfinite(arr).all():
        return
    bad = ~np.isfinite(arr)
    first = tuple(int(k) for k in np.argwhere(bad)[0])
    raise TerrainError(f"{where}: {int(bad.sum())} non-finite {what} (NaN or inf), "
                       f"the first at index {first}")


def _check_heights(arr, where):
    """Raise TerrainError unless ``arr`` is a 2-D grid of >= 2x2 finite values."""
    _check_shape(arr.shape, where)
    _check_finite(arr, where)


def check_file_memory(shape, where):
    """TerrainMemoryError if loading a heightmap of ``shape`` would need more memory than
    is available (:data:`taichi_vehicle.memory.TERRAIN_BYTES_PER_NODE` per node)."""
    nx, ny = (int(n) for n in shape)
    need, have = _memory.terrain_bytes(nx * ny), _memory.available_bytes()
    if have is not None and need > have:
        raise TerrainMemoryError(
            f"{where}: a {nx:,} x {ny:,} heightmap ({nx * ny:,} nodes) needs about "
            f"{_memory.format_bytes(need)} to load ({_memory.TERRAIN_BYTES_PER_NODE} bytes per "
            f"node: its heights, their interpolation data and the simulator's copy), but "
            f"{_memory.format_bytes(have)} of memory is available; use a smaller or coarser map")


@dataclass(frozen=True, eq=False)
class Heightmap:
    """Heights on a regular grid: ``heights[i, j]`` at ``(x0 + i*dx, y0 + j*dy)``.

    ``heights`` (nx, ny) float64 (stored as a read-only copy), ``size`` (Lx, Ly) in metres,
    ``origin`` (x0, y0), ``source`` a file path or a description such as
    ``"fractal(seed=3, ...)"`` used in error messages.
    """

    heights: np.ndarray
    size: tuple[float, float]
    origin: tuple[float, float] = (0.0, 0.0)
    source: str = "<array>"

    def __post_init__(self):
        where = f"terrain {self.source!r}"
        try:
            arr = np.array(self.heights, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TerrainError(f"{where}: heights are not a numeric array ({exc})") from None
        _check_heights(arr, where)
        arr.flags.writeable = False
        object.__setattr__(self, "heights", arr)
        object.__setattr__(self, "size", _pair(self.size, "size", where, positive=True))
        object.__setattr__(self, "origin", _pair(self.origin, "origin", where))

    @classmethod
    def _adopt(cls, heights, size, origin=(0.0, 0.0), source="<array>") -> "Heightmap":
        """A Heightmap around ``heights`` without copying it: a float64 C-contiguous array
        that the caller hands over (it is made read-only). Checked like the constructor."""
        where = f"terrain {source!r}"
        if not (isinstance(heights, np.ndarray) and heights.dtype == np.float64
                and heights.flags.c_contiguous):
            return cls(heights, size, origin, source)
        _check_heights(heights, where)
        heights.flags.writeable = False
        hm = object.__new__(cls)
        object.__setattr__(hm, "heights", heights)
        object.__setattr__(hm, "size", _pair(size, "size", where, positive=True))
        object.__setattr__(hm, "origin", _pair(origin, "origin", where))
        object.__setattr__(hm, "source", source)
        return hm

    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny): the number of nodes along x and y."""
        return self.heights.shape

    @property
    def dx(self) -> float:
        """Node spacing along x: Lx/(nx-1)."""
        return self.size[0] / (self.shape[0] - 1)

    @property
    def dy(self) -> float:
        """Node spacing along y: Ly/(ny-1)."""
        return self.size[1] / (self.shape[1] - 1)

    @property
    def hmax(self) -> float:
        """The largest node height."""
        return float(self.heights.max())

    @property
    def hmin(self) -> float:
        """The smallest node height."""
        return float(self.heights.min())


def _resolve(path, base_dir):
    p = Path(path)
    if base_dir is not None and not p.is_absolute():
        p = Path(base_dir) / p
    return p, f"terrain file {str(p)!r}"


def file_shape(path, base_dir=None) -> tuple[int, int]:
    """(nx, ny) of a heightmap file, from its header alone (nothing is decoded):
    ``np.load(mmap_mode="r")`` for ``.npy``, the IHDR chunk for PNG. TerrainError (naming
    the file) for a missing or unreadable file, a wrong extension or a grid that is not
    2-D with at least 2 nodes per axis."""
    p, where = _resolve(path, base_dir)
    ext = _check_path(p, where)
    if ext == ".npy":
        shape = _npy_header(p, where)[0].shape
    else:
        shape = _png_header(p, where)[:2]       # (width, height): columns run along x
    _check_shape(shape, where)
    return tuple(int(n) for n in shape)


def _check_path(p, where):
    ext = p.suffix.lower()
    if ext not in (".npy", ".png"):
        raise TerrainError(f"{where}: unsupported extension {p.suffix!r}; a heightmap must be "
                           "a .npy array or a greyscale .png")
    if not p.is_file():
        raise TerrainError(f"{where}: no such file")
    return ext


def _npy_header(p, where):
    """The file's array, memory-mapped (its header read, no data): a numpy.memmap."""
    try:
        arr = np.load(p, mmap_mode="r", allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - any failure means an unreadable file
        raise TerrainError(f"{where}: unreadable .npy file ({exc})") from None
    if not isinstance(arr, np.ndarray):
        if hasattr(arr, "close"):
            arr.close()
        raise TerrainError(f"{where}: not a single .npy array")
    if arr.dtype.kind not in "iuf":
        raise TerrainError(f"{where}: heights must be real numbers, got dtype {arr.dtype}")
    return arr, 1.0


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_COLOURS = {0: "greyscale", 2: "an RGB image", 3: "a palette (mode P) image",
                4: "a greyscale image with alpha (mode LA)", 6: "an RGBA image"}


def _png_header(p, where):
    """(width, height, bit depth, colour type) from a PNG's IHDR chunk (read, not decoded,
    so that a huge image is refused before Pillow allocates it)."""
    try:
        with open(p, "rb") as fh:
            head = fh.read(33)
    except OSError as exc:
        raise TerrainError(f"{where}: unreadable file ({exc})") from None
    if len(head) < 33 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        _not_png(p, where)
    width, height, depth, colour = struct.unpack(">IIBB", head[16:26])
    return width, height, depth, colour


def _not_png(p, where):
    """Raise the TerrainError for a file without a PNG header: what Pillow takes it for."""
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(p) as img:        # identifies the format, decodes nothing
                fmt = img.format
    except Exception as exc:  # noqa: BLE001 - corrupt, truncated, not an image ...
        raise TerrainError(f"{where}: unreadable or corrupt PNG ({exc})") from None
    raise TerrainError(f"{where}: not a PNG file (its content is {fmt})")


def load_heightmap(path, size, origin=(0.0, 0.0), height_scale=1.0, height_offset=0.0,
                   base_dir=None) -> Heightmap:
    """Read a heightmap from a ``.npy`` or greyscale ``.png`` file.

    ``.npy``: a 2-D real numeric array, ``heights = height_offset + height_scale * array``
    (first axis along x). ``.png``: mode L (8-bit, max 255) or I;16/I;16B/I;16L/I (16-bit,
    full depth, max 65535); ``heights = height_offset + height_scale * value / max`` and
    ``heights = img[::-1, :].T`` (the image's top row is the largest y, columns along x).
    A relative ``path`` is taken relative to ``base_dir`` when given. ``size`` = (Lx, Ly).
    Every problem raises TerrainError naming the resolved file.

    The file's header is read first: a grid that would not fit in the memory available
    (:func:`check_file_memory`) is refused before its data is read (TerrainMemoryError,
    also a :class:`taichi_vehicle.memory.MemoryLimitError`). The heights are then made in
    one float64 array (about 8 bytes per node besides the file's own pixels).
    """
    p, where = _resolve(path, base_dir)
    size = _pair(size, "size", where, positive=True)
    origin = _pair(origin, "origin", where)
    scale, offset = _pair((height_scale, height_offset), "height_scale/height_offset", where)
    ext = _check_path(p, where)
    if ext == ".npy":
        mm, maxval = _npy_header(p, where)
        _check_shape(mm.shape, where)   # dimensionality and size first: clearer than a scale error
        check_file_memory(mm.shape, where)
        heights = np.empty(mm.shape, dtype=np.float64)
        try:
            np.copyto(heights, mm, casting="unsafe")   # converted from the mapped file, C order
        except (OSError, ValueError) as exc:
            raise TerrainError(f"{where}: unreadable .npy file ({exc})") from None
        finally:
            del mm
    else:
        heights, maxval = _read_png(p, where)
    _check_finite(heights, where)
    with np.errstate(over="ignore", invalid="ignore"):
        if maxval != 1.0:                      # same arithmetic as offset + scale * (v / max)
            heights /= maxval
        heights *= scale
        heights += offset
    if not np.isfinite(heights).all():
        bad = ~np.isfinite(heights)
        first = tuple(int(k) for k in np.argwhere(bad)[0])
        raise TerrainError(f"{where}: heights = height_offset + height_scale * value"
                           f"{'' if maxval == 1.0 else f' / {maxval:g}'} overflow float64 at "
                           f"{int(bad.sum())} nodes, the first at index {first} (height_scale = "
                           f"{scale:g}, height_offset = {offset:g}); use a smaller height_scale")
    return Heightmap._adopt(heights, size, origin, str(p))


def _read_png(p, where):
    """The heights of a greyscale PNG as a C-ordered float64 (nx, ny) array (raw pixel
    values, image rows reversed and transposed) and its full-scale value (255 or 65535).
    The size is checked against the memory available from the header, before decoding."""
    from PIL import Image  # Pillow is only needed for PNG heightmaps

    width, height, depth, colour = _png_header(p, where)
    if colour != 0:
        raise TerrainError(f"{where}: {_PNG_COLOURS.get(colour, f'a colour type {colour} image')}; "
                           "a heightmap PNG must be greyscale (mode L or I;16)")
    _check_shape((width, height), where)
    check_file_memory((width, height), where)
    try:
        with warnings.catch_warnings():
            # the memory check above replaces Pillow's decompression-bomb guard
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            limit = Image.MAX_IMAGE_PIXELS
            try:
                if limit is not None and width * height > limit:
                    Image.MAX_IMAGE_PIXELS = width * height
                with Image.open(p) as img:
                    fmt, mode = img.format, img.mode
                    arr = None
                    if fmt == "PNG" and mode in ("L", "I;16", "I;16B", "I;16L", "I"):
                        img.load()
                        arr = np.asarray(img)
            finally:
                Image.MAX_IMAGE_PIXELS = limit
    except Exception as exc:  # noqa: BLE001 - corrupt, truncated, not an image ...
        raise TerrainError(f"{where}: unreadable or corrupt PNG ({exc})") from None
    if fmt != "PNG":
        raise TerrainError(f"{where}: not a PNG file (its content is {fmt})")
    if arr is None:
        desc = _BAD_MODES.get(mode, f"a mode {mode} image")
        raise TerrainError(f"{where}: {desc}; a heightmap PNG must be greyscale "
                           "(mode L or I;16)")
    if arr.ndim != 2:
        _check_shape(arr.shape, where)
    if mode != "L" and arr.size and (arr.min() < 0 or arr.max() > _MAX16):
        raise TerrainError(f"{where}: pixel values outside the 16-bit range 0..65535")
    heights = np.empty((arr.shape[1], arr.shape[0]), dtype=np.float64)
    heights[...] = arr[::-1, :].T
    return heights, (255.0 if mode == "L" else _MAX16)


def fd_weights(offsets, order=1) -> np.ndarray:
    """Finite-difference weights (Fornberg's algorithm) for the ``order``-th derivative at 0.

    ``offsets`` are the stencil positions in units of the spacing; the weights reproduce the
    derivative of any polynomial of degree < len(offsets) exactly (divide by spacing**order).
    """
    xs = np.asarray(offsets, dtype=np.float64).ravel()
    n, m = xs.size, int(order)
    if m < 0 or n <= m or len(set(xs.tolist())) != n:
        raise ValueError(f"fd_weights needs more than {m} distinct offsets, got {offsets!r}")
    c = np.zeros((n, m + 1))
    c[0, 0] = 1.0
    c1, c4 = 1.0, xs[0]
    for i in range(1, n):
        mn, c2, c5, c4 = min(i, m), 1.0, c4, xs[i]
        for j in range(i):
            c3 = xs[i] - xs[j]
            c2 *= c3
            if j == i - 1:
                for k in range(mn, 0, -1):
                    c[i, k] = c1 * (k * c[i - 1, k - 1] - c5 * c[i - 1, k]) / c2
                c[i, 0] = -c1 * c5 * c[i - 1, 0] / c2
            for k in range(mn, 0, -1):
                c[j, k] = (c4 * c[j, k] - k * c[j, k - 1]) / c3
            c[j, 0] = c4 * c[j, 0] / c3
        c1 = c2
    return c[:, m]


def _axis_derivative(f, spacing, axis, out=None):
    """d f / d(axis) on nodes of a 2-D ``f``: 5 nearest nodes (all of them when fewer than
    5), Fornberg. Written into ``out`` (any float64 view of f's shape) in blocks of about
    :data:`BLOCK` nodes, so that the temporaries stay small whatever the grid."""
    if out is None:
        out = np.empty(f.shape)
    n = f.shape[axis]
    m = min(5, n)
    k = np.arange(n)
    rel = k - np.clip(k - 2, 0, n - m)     # the node's place in its stencil
    other = f.shape[1 - axis]
    for r in np.unique(rel):
        ks = np.flatnonzero(rel == r)      # a contiguous run of nodes
        a, b = int(ks[0]), int(ks[-1]) + 1
        w = fd_weights(np.arange(m) - r, 1) / spacing
        if axis == 0:                      # blocks of whole rows
            step = max(1, BLOCK // max(1, other))
            for s0 in range(a, b, step):
                s1 = min(b, s0 + step)
                acc = out[s0:s1]
                acc[...] = 0.0
                for q in range(m):
                    acc += w[q] * f[s0 - r + q:s1 - r + q]
        else:                              # blocks of rows, the stencil along each row
            step = max(1, BLOCK // max(1, b - a))
            for s0 in range(0, other, step):
                s1 = min(other, s0 + step)
                acc = out[s0:s1, a:b]
                acc[...] = 0.0
                for q in range(m):
                    acc += w[q] * f[s0:s1, a - r + q:b - r + q]
    return out


def node_data(hm: Heightmap, out=None) -> np.ndarray:
    """(nx, ny, 4) float64: ``[h, dh/dx, dh/dy, d2h/dxdy]`` per node, per metre.

    ``out``: an (nx, ny, 4) float64 array to write into (e.g. a terrain's rows of the
    packed table); nothing else of the grid's size is allocated."""
    f = hm.heights
    if out is None:
        out = np.empty(f.shape + (4,))
    if out.shape != f.shape + (4,) or out.dtype != np.float64:
        raise TerrainError(f"terrain {hm.source!r}: node_data out must be float64 of shape "
                           f"{f.shape + (4,)}, got {out.dtype} {out.shape}")
    out[..., 0] = f
    with np.errstate(over="ignore", invalid="ignore"):   # checked by terrain_set.check_precision
        _axis_derivative(f, hm.dx, 0, out[..., 1])
        _axis_derivative(f, hm.dy, 1, out[..., 2])
        # tensor product: the x stencil on the y-derivative
        _axis_derivative(out[..., 2], hm.dx, 0, out[..., 3])
    return out


def _basis(t):
    """Hermite basis ``((phi0, psi0, phi0', psi0'), (phi1, psi1, phi1', psi1'))`` at t."""
    t2, t3 = t * t, t * t * t
    return ((2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, 6 * t2 - 6 * t, 3 * t2 - 4 * t + 1),
            (-2 * t3 + 3 * t2, t3 - t2, -6 * t2 + 6 * t, 3 * t2 - 2 * t))


def _hermite(data, offset, nx, ny, x0, y0, dx, dy, x, y):
    """Bicubic Hermite value and gradient; ``data`` (N, 4) flat, node (i, j) at offset+i*ny+j."""
    u, v = (x - x0) / dx, (y - y0) / dy
    nan = np.isnan(u) | np.isnan(v)
    uc = np.clip(np.where(np.isnan(u), 0.0, u), 0.0, nx - 1)
    vc = np.clip(np.where(np.isnan(v), 0.0, v), 0.0, ny - 1)
    i = np.minimum(np.floor(uc).astype(np.int64), nx - 2)
    j = np.minimum(np.floor(vc).astype(np.int64), ny - 2)
    t, s = uc - i, vc - j
    bt, bs = _basis(t), _basis(s)
    base = offset + i * ny + j
    h = ht = hs = 0.0
    for a in (0, 1):
        pa, qa, dpa, dqa = bt[a]
        for b in (0, 1):
            pb, qb, dpb, dqb = bs[b]
            nd = data[base + a * ny + b]
            f, fx, fy, fxy = nd[..., 0], dx * nd[..., 1], dy * nd[..., 2], dx * dy * nd[..., 3]
            h = h + (f * pa * pb + fx * qa * pb + fy * pa * qb + fxy * qa * qb)
            ht = ht + (f * dpa * pb + fx * dqa * pb + fy * dpa * qb + fxy * dqa * qb)
            hs = hs + (f * pa * dpb + fx * qa * dpb + fy * pa * dqb + fxy * qa * dqb)
    hx = np.where((u >= 0) & (u <= nx - 1), ht / dx, 0.0)
    hy = np.where((v >= 0) & (v <= ny - 1), hs / dy, 0.0)
    if nan.any():
        h, hx, hy = (np.where(nan, np.nan, q) for q in (h, hx, hy))
    return (np.asarray(h, np.float64), np.asarray(hx, np.float64), np.asarray(hy, np.float64))


def evaluate(hm: Heightmap, x, y, *, nodes=None):
    """``(h, dh/dx, dh/dy)`` at points ``(x, y)`` (broadcast arrays), float64.

    ``nodes`` may pass precomputed :func:`node_data` of ``hm``. Off the grid the height is
    the edge's (clamped) and the outward gradient component is zero (module docstring).
    """
    nd = node_data(hm) if nodes is None else np.asarray(nodes, dtype=np.float64)
    if nd.shape != hm.shape + (4,):
        raise TerrainError(f"terrain {hm.source!r}: nodes have shape {nd.shape}, "
                           f"expected {hm.shape + (4,)}")
    x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
    nx, ny = hm.shape
    return _hermite(nd.reshape(-1, 4), 0, nx, ny, hm.origin[0], hm.origin[1],
                    hm.dx, hm.dy, x, y)


def sample_function(f, size, origin=(0.0, 0.0), shape=(65, 65), source="<function>"):
    """A Heightmap of ``f(X, Y)`` (vectorised, X and Y of shape ``shape``, 'ij' indexing)."""
    where = f"terrain {source!r}"
    size, origin = _pair(size, "size", where, positive=True), _pair(origin, "origin", where)
    try:
        nx, ny = (int(n) for n in shape)
    except (TypeError, ValueError):
        raise TerrainError(f"{where}: shape must be two integers, got {shape!r}") from None
    if nx < 2 or ny < 2:
        raise TerrainError(f"{where}: shape needs at least 2 nodes per axis, got {shape!r}")
    xs = origin[0] + np.arange(nx) * (size[0] / (nx - 1))
    ys = origin[1] + np.arange(ny) * (size[1] / (ny - 1))
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    heights = np.broadcast_to(np.asarray(f(X, Y), dtype=np.float64), (nx, ny))
    return Heightmap(heights, size, origin, source)


def pack_terrains(heightmaps):
    """``(data, meta)`` for several terrains in one flat table.

    ``data`` (N_total, 4): each terrain's :func:`node_data` in C order (row
    ``offset + i*ny + j``), concatenated; ``meta`` (T, 8) float64 rows
    ``[offset, nx, ny, x0, y0, dx, dy, hmax]``.
    """
    hms = list(heightmaps)
    if not hms or not all(isinstance(hm, Heightmap) for hm in hms):
        raise TerrainError("pack_terrains needs a non-empty list of Heightmap objects")
    data = np.empty((sum(hm.heights.size for hm in hms), 4))
    meta, offset = [], 0
    for hm in hms:
        nx, ny = hm.shape
        node_data(hm, out=data[offset:offset + nx * ny].reshape(nx, ny, 4))
        meta.append([offset, nx, ny, hm.origin[0], hm.origin[1], hm.dx, hm.dy, hm.hmax])
        offset += nx * ny
    return data, np.asarray(meta, dtype=np.float64)


def evaluate_packed(data, meta, terrain_index, x, y):
    """``(h, dh/dx, dh/dy)`` at ``(x, y)`` on terrain ``terrain_index`` (all broadcast).

    Identical to :func:`evaluate` on each terrain (same arithmetic, same order).
    """
    data = np.asarray(data, dtype=np.float64)
    meta = np.asarray(meta, dtype=np.float64)
    if data.ndim != 2 or data.shape[1] != 4 or meta.ndim != 2 or meta.shape[1] != 8:
        raise TerrainError(f"evaluate_packed: data must be (N, 4) and meta (T, 8), got "
                           f"{data.shape} and {meta.shape}")
    k = np.asarray(terrain_index)
    if k.dtype.kind not in "iu":
        raise TerrainError(f"evaluate_packed: terrain_index must be integers, got {k.dtype}")
    if k.size and (k.min() < 0 or k.max() >= meta.shape[0]):
        raise TerrainError(f"evaluate_packed: terrain_index outside 0..{meta.shape[0] - 1}")
    k, x, y = np.broadcast_arrays(k, np.asarray(x, np.float64), np.asarray(y, np.float64))
    m = meta[k]
    off, nx, ny = (m[..., c].astype(np.int64) for c in range(3))
    return _hermite(data, off, nx, ny, m[..., 3], m[..., 4], m[..., 5], m[..., 6], x, y)
