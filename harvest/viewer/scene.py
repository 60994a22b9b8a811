"""What the plan viewer draws, as meshcat objects: obstacles, skeletons, the cut pose, the cloud.

Everything here is in the robot base frame; the caller puts it under a node posed at
``T_world_base``. Primitives are tessellated and merged into one mesh per part (a scene can
hold hundreds of cloud obstacles, and meshcat has no capsule; three.js cylinders run along y).
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Sequence

import meshcat.geometry as mg
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from harvest.types import FRUIT_NAMES, CameraIntrinsics, CutPose, Detection, Frame, Primitive

PART_COLORS = {  # [0xRRGGBB] collision geometry, by Primitive.part
    "stem": 0x2E8B57, "peduncle": 0xB8C43A, "subpeduncle": 0xB8C43A, "fruit": 0xE5533D,
    "calyx": 0x3F7F3F, "leaf": 0x7CCB5B, "wire": 0xB0B0B0, "background": 0x8A8AA8, "cutter": 0xFF9800,
}
TARGET_COLOR, OTHER_COLOR, CUT_COLOR, PATH_COLOR = 0xFFD400, 0x33C7E6, 0xFF00E0, 0xFF66F0
BONES = (("S1", "S2"), ("S2", "P3"), ("P3", "P4"), ("P4", "P5"))
Mesh = tuple[np.ndarray, np.ndarray]
"""(V, 3) vertices [m] and (F, 3) triangle indices."""


def _sphere(n_lon: int = 14, n_lat: int = 8) -> Mesh:
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    ring = np.stack([np.outer(np.sin(lat), np.cos(lon)), np.outer(np.sin(lat), np.sin(lon)),
                     np.repeat(np.cos(lat)[:, None], n_lon, 1)], -1).reshape(-1, 3)
    V = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    F = []
    for j in range(n_lon):
        k = (j + 1) % n_lon
        F.append((0, 1 + j, 1 + k))
        for i in range(n_lat - 2):
            a, b = 1 + i * n_lon, 1 + (i + 1) * n_lon
            F += [(a + j, b + j, b + k), (a + j, b + k, a + k)]
        last = 1 + (n_lat - 2) * n_lon
        F.append((len(V) - 1, last + k, last + j))
    return V, np.array(F)


def _cylinder(n: int = 14) -> Mesh:
    """Unit radius, unit height along z, centred, with caps."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    side = np.vstack([np.stack([c, s, np.full(n, -0.5)], 1), np.stack([c, s, np.full(n, 0.5)], 1)])
    caps = np.vstack([side, [[0, 0, -0.5], [0, 0, 0.5]]])
    F = []
    for j in range(n):
        k = (j + 1) % n
        F += [(j, k, n + k), (j, n + k, n + j), (2 * n, k, j), (2 * n + 1, n + j, n + k)]
    return caps, np.array(F)


def _box() -> Mesh:
    V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    F = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
         (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    return V, np.array(F)


_UNIT = {"sphere": _sphere(), "cylinder": _cylinder(), "box": _box()}


def _place(mesh: Mesh, scale: Sequence[float], T: np.ndarray, offset: Sequence[float] = (0, 0, 0)) -> Mesh:
    V = mesh[0] * np.asarray(scale, dtype=float) + np.asarray(offset, dtype=float)
    return V @ T[:3, :3].T + T[:3, 3], mesh[1]


def primitive_mesh(kind: str, size: Sequence[float], T: np.ndarray) -> list[Mesh]:
    """Triangles of one primitive (see harvest.types.Primitive for ``size``) posed at ``T``."""
    if kind == "sphere":
        return [_place(_UNIT["sphere"], [size[0]] * 3, T)]
    if kind == "ellipsoid":
        return [_place(_UNIT["sphere"], size, T)]
    if kind == "box":
        return [_place(_UNIT["box"], size, T)]
    r, length = size[0], size[1]
    out = [_place(_UNIT["cylinder"], [r, r, length], T)]
    if kind == "capsule":  # cylinder part along z plus two end spheres
        out += [_place(_UNIT["sphere"], [r] * 3, T, (0, 0, s * length / 2)) for s in (-1, 1)]
    return out


def merge(meshes: Iterable[Mesh]) -> Mesh:
    Vs, Fs, n = [], [], 0
    for V, F in meshes:
        Vs.append(V)
        Fs.append(F + n)
        n += len(V)
    return np.vstack(Vs), np.vstack(Fs)


def mesh_object(mesh: Mesh, color: int, opacity: float = 1.0, wireframe: bool = False) -> mg.Mesh:
    geom = mg.TriangularMeshGeometry(mesh[0], mesh[1])
    mat = mg.MeshPhongMaterial(color=color, opacity=opacity, transparent=opacity < 1, wireframe=wireframe)
    return mg.Mesh(geom, mat)


def obstacle_groups(prims: Sequence[Primitive]) -> dict[str, Mesh]:
    """part -> one merged mesh of every primitive of that part."""
    parts: dict[str, list[Mesh]] = {}
    for p in prims:
        parts.setdefault(p.part, []).extend(primitive_mesh(p.kind, p.size, p.T_base_prim))
    return {part: merge(m) for part, m in parts.items()}


def skeleton_meshes(det: Detection, T_base_camera: np.ndarray) -> tuple[Mesh | None, Mesh | None]:
    """(keypoints + bones, fruit spheres) of one detection, in the base frame."""
    R, t = T_base_camera[:3, :3], T_base_camera[:3, 3]
    kp = {k: R @ np.asarray(v, dtype=float) + t for k, v in det.kpts3d.items()}
    parts: list[Mesh] = [_place(_UNIT["sphere"], [0.006] * 3, _at(p)) for k, p in kp.items() if k not in FRUIT_NAMES]
    for a, b in BONES:
        if a in kp and b in kp and np.linalg.norm(kp[b] - kp[a]) > 1e-6:
            parts.append(_place(_UNIT["cylinder"], [0.0025, 0.0025, float(np.linalg.norm(kp[b] - kp[a]))], _segment(kp[a], kp[b])))
    fruits = [_place(_UNIT["sphere"], [det.fruit_radius.get(k, 0.025)] * 3, _at(p)) for k, p in kp.items() if k in FRUIT_NAMES]
    return (merge(parts) if parts else None), (merge(fruits) if fruits else None)


def _at(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _segment(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose whose z axis runs from a to b, centred between them."""
    z = (b - a) / np.linalg.norm(b - a)
    x = np.cross(z, [1.0, 0, 0] if abs(z[0]) < 0.9 else [0, 1.0, 0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = (a + b) / 2
    return T


def lines_object(segments: np.ndarray, colors: np.ndarray | int) -> mg.LineSegments:
    """(M, 2, 3) segments; colors (M, 2, 3) in [0, 1] or one 0xRRGGBB."""
    P = np.asarray(segments, dtype=np.float32).reshape(-1, 3).T
    if isinstance(colors, int):
        return mg.LineSegments(mg.PointsGeometry(P), mg.LineBasicMaterial(color=colors))
    C = np.asarray(colors, dtype=np.float32).reshape(-1, 3).T
    return mg.LineSegments(mg.PointsGeometry(P, C), mg.LineBasicMaterial(vertexColors=True))


def triad_segments(T: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    o = T[:3, 3]
    seg = np.stack([np.stack([o, o + scale * T[:3, i]]) for i in range(3)])
    col = np.repeat(np.eye(3)[:, None, :], 2, 1)
    return seg, col


def cut_objects(cut: CutPose) -> tuple[mg.Mesh, mg.LineSegments]:
    """A sphere at the cut point; TCP triads at the cut and pre-cut poses joined by the approach."""
    ball = mesh_object(_place(_UNIT["sphere"], [0.007] * 3, _at(cut.point)), CUT_COLOR)
    s1, c1 = triad_segments(cut.T_base_tcp, 0.06)
    s2, c2 = triad_segments(cut.T_base_precut, 0.04)
    s3 = np.stack([cut.T_base_precut[:3, 3], cut.T_base_tcp[:3, 3]])[None]
    c3 = np.ones((1, 2, 3)) * [1.0, 0.0, 0.88]
    return ball, lines_object(np.vstack([s1, s2, s3]), np.vstack([c1, c2, c3]))


def camera_frustum(T_base_camera: np.ndarray, cam: CameraIntrinsics, depth: float = 0.12) -> mg.LineSegments:
    uv = np.array([[0, 0], [cam.width, 0], [cam.width, cam.height], [0, cam.height]], dtype=float)
    corners = cam.deproject(uv, np.full(4, depth)) @ T_base_camera[:3, :3].T + T_base_camera[:3, 3]
    o = T_base_camera[:3, 3]
    seg = [np.stack([o, c]) for c in corners] + [np.stack([corners[i], corners[(i + 1) % 4]]) for i in range(4)]
    return lines_object(np.stack(seg), 0xDDDDDD)


def frame_cloud(frame: Frame, T_base_camera: np.ndarray, max_points: int, voxel: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """Deprojected, voxel-subsampled points (N, 3) [m, base frame] and colours (N, 3) in [0, 1]."""
    v, u = np.nonzero(frame.depth > 0)
    z = frame.depth[v, u].astype(float)
    P = frame.camera.deproject(np.stack([u + 0.5, v + 0.5], 1), z) @ T_base_camera[:3, :3].T + T_base_camera[:3, 3]
    C = frame.rgb[v, u].astype(np.float32) / 255.0
    if len(P) == 0:
        return P.reshape(0, 3), C.reshape(0, 3)
    cell = np.floor(P / voxel).astype(np.int64)
    cell -= cell.min(0)
    n = cell.max(0) + 1
    _, keep = np.unique((cell[:, 0] * n[1] + cell[:, 1]) * n[2] + cell[:, 2], return_index=True)  # one point per voxel
    keep.sort()
    if len(keep) > max_points:  # an even stride keeps the cloud's look; deterministic
        keep = keep[np.linspace(0, len(keep) - 1, max_points).astype(int)]
    return P[keep], C[keep]


def cloud_object(P: np.ndarray, C: np.ndarray, size: float = 0.005) -> mg.Points:
    return mg.PointCloud(P.T.astype(np.float32), C.T.astype(np.float32), size=size)


def text_panel_object(lines: Sequence[str], width: float = 0.8, px: int = 1024) -> mg.Mesh:
    """A thin board ``width`` [m] wide showing a few lines of text, in its local xy plane (+z faces
    the reader, +y up)."""
    font = ImageFont.load_default(size=28)
    h = 16 + 38 * len(lines)
    im = Image.new("RGB", (px, h), (20, 20, 30))
    d = ImageDraw.Draw(im)
    for i, line in enumerate(lines):
        d.text((16, 10 + 38 * i), line, fill=(255, 255, 255), font=font)
    buf = io.BytesIO()
    im.save(buf, format="PNG")
    tex = mg.ImageTexture(mg.PngImage(buf.getvalue()))
    return mg.Mesh(mg.Box([width, width * h / px, 0.001]), mg.MeshBasicMaterial(map=tex))


def floor_grid(points_world: np.ndarray, cell: float = 0.25, margin: float = 0.5) -> np.ndarray:
    """(M, 2, 3) one-cell segments of a floor grid (world z = 0) under ``points_world``."""
    lo = np.floor((points_world[:, :2].min(0) - margin) / cell) * cell
    hi = np.ceil((points_world[:, :2].max(0) + margin) / cell) * cell
    xs, ys = np.arange(lo[0], hi[0] + cell / 2, cell), np.arange(lo[1], hi[1] + cell / 2, cell)
    seg = [((x, y, 0), (x + cell, y, 0)) for x in xs[:-1] for y in ys]
    seg += [((x, y, 0), (x, y + cell, 0)) for x in xs for y in ys[:-1]]
    return np.array(seg, dtype=float)


def default_view(points_world: np.ndarray, toward: np.ndarray, fov_deg: float = 75.0) -> tuple[np.ndarray, np.ndarray]:
    """Camera (target, position) in the world frame that frames ``points_world``, looking from the
    side of the ``toward`` direction (robot -> plant), slightly from above and behind the robot."""
    lo, hi = points_world.min(0), points_world.max(0)
    target = (lo + hi) / 2
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.3)
    d = np.array([toward[0], toward[1], 0.0])
    d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else np.array([1.0, 0, 0])
    side = np.cross([0, 0, 1.0], d)
    view = -0.55 * d - 0.85 * side + 0.32 * np.array([0, 0, 1.0])
    dist = radius / np.tan(np.radians(fov_deg) / 2) * 1.2
    return target, target + dist * view / np.linalg.norm(view)
