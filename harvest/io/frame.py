"""The frame folder format and the JSON formats (labels, scene, detections).

A frame folder holds ``rgb.png`` (8-bit RGB), ``depth.png`` (16-bit, units of ``depth_scale``,
0 = no data), ``camera.json`` and optionally ``labels.json`` and ``scene.json``.
Every reader validates and raises :class:`FrameError` naming the file, the field and what is valid.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from harvest.errors import FrameError
from harvest.types import (
    FRUIT_NAMES,
    KEYPOINT_NAMES,
    PRIMITIVE_KINDS,
    VISIBILITIES,
    Bunch,
    CameraIntrinsics,
    Detection,
    Frame,
    Labels,
    Primitive,
    SceneGeometry,
)

CAMERA_FIELDS = ("width", "height", "fx", "fy", "cx", "cy", "depth_scale", "T_base_camera")


# ---------------------------------------------------------------------------------------------
# small helpers


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write a file so that readers never see it half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: Path, obj: Any) -> None:
    write_atomic(path, json.dumps(obj, indent=1, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_json(path: Path) -> Any:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FrameError("file not found", source=str(path)) from None
    except (OSError, UnicodeDecodeError) as e:
        raise FrameError(f"cannot read: {e}", source=str(path)) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise FrameError(f"invalid JSON ({e})", source=str(path)) from None


def _number(value: Any, src: str, fld: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FrameError(f"must be a number, got {value!r}", source=src, field=fld)
    v = float(value)
    if not math.isfinite(v):
        raise FrameError(f"must be finite, got {value!r}", source=src, field=fld)
    if positive and v <= 0:
        raise FrameError(f"must be > 0, got {value!r}", source=src, field=fld)
    return v


def _vector(value: Any, n: int, src: str, fld: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise FrameError(f"must be a list of {n} numbers, got {value!r}", source=src, field=fld)
    return np.array([_number(v, src, f"{fld}[{i}]") for i, v in enumerate(value)], dtype=float)


def rigid_transform(value: Any, src: str, fld: str) -> np.ndarray:
    """Validate a 4x4 row-major nested list as a rigid transform."""
    if not isinstance(value, (list, tuple)) or len(value) != 4:
        raise FrameError("must be a 4x4 nested list (row-major)", source=src, field=fld)
    T = np.stack([_vector(row, 4, src, f"{fld}[{i}]") for i, row in enumerate(value)])
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise FrameError(f"last row must be [0, 0, 0, 1], got {T[3].tolist()}", source=src, field=fld)
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise FrameError(
            "rotation part is not orthonormal with det +1 (not a rigid transform)",
            source=src,
            field=fld,
        )
    return T


# ---------------------------------------------------------------------------------------------
# camera.json


def camera_to_json(camera: CameraIntrinsics, T_base_camera: np.ndarray) -> dict[str, Any]:
    return {
        "width": camera.width,
        "height": camera.height,
        "fx": camera.fx,
        "fy": camera.fy,
        "cx": camera.cx,
        "cy": camera.cy,
        "depth_scale": camera.depth_scale,
        "T_base_camera": np.asarray(T_base_camera, dtype=float).tolist(),
    }


def camera_from_json(data: Any, src: str) -> tuple[CameraIntrinsics, np.ndarray]:
    if not isinstance(data, Mapping):
        raise FrameError("must be a JSON object with fields " + ", ".join(CAMERA_FIELDS), source=src)
    extra = sorted(set(data) - set(CAMERA_FIELDS))
    if extra:
        warnings.warn(f"{src}: ignoring unknown fields {extra}", stacklevel=2)
    for name in ("width", "height", "fx", "fy", "cx", "cy", "T_base_camera"):
        if name not in data:
            raise FrameError(f"missing (required: {', '.join(CAMERA_FIELDS)})", source=src, field=name)
    for name in ("width", "height"):
        v = data[name]
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise FrameError(f"must be a positive integer, got {v!r}", source=src, field=name)
    cam = CameraIntrinsics(
        width=int(data["width"]),
        height=int(data["height"]),
        fx=_number(data["fx"], src, "fx", positive=True),
        fy=_number(data["fy"], src, "fy", positive=True),
        cx=_number(data["cx"], src, "cx"),
        cy=_number(data["cy"], src, "cy"),
        depth_scale=_number(data.get("depth_scale", 0.001), src, "depth_scale", positive=True),
    )
    T = rigid_transform(data["T_base_camera"], src, "T_base_camera")
    return cam, T


# ---------------------------------------------------------------------------------------------
# labels.json and detections.json


def bunch_to_json(b: Bunch) -> dict[str, Any]:
    out: dict[str, Any] = {
        "bbox2d": [float(x) for x in b.bbox2d],
        "bbox3d": [float(x) for x in b.bbox3d],
        "kpts2d": {k: [float(x) for x in v] for k, v in b.kpts2d.items()},
        "kpts3d": {k: [float(x) for x in v] for k, v in b.kpts3d.items()},
        "visibility": dict(b.visibility),
        "fruit_radius": {k: float(v) for k, v in b.fruit_radius.items()},
    }
    if b.ripeness is not None:
        out["ripeness"] = float(b.ripeness)
    if b.fruit_ripeness:
        out["fruit_ripeness"] = {k: float(v) for k, v in b.fruit_ripeness.items()}
    if isinstance(b, Detection):
        out.update(
            score=float(b.score),
            source=b.source,
            confidence={k: float(v) for k, v in b.confidence.items()},
            method3d=dict(b.method3d),
            ripeness=None if b.ripeness is None else float(b.ripeness),
            ripeness_sigma=None if b.ripeness_sigma is None else float(b.ripeness_sigma),
            fruit_axis={k: [float(x) for x in v] for k, v in b.fruit_axis.items()},
            sigma3d={k: float(v) for k, v in b.sigma3d.items()},
        )
    return out


def _points(value: Any, dim: int, src: str, fld: str) -> dict[str, np.ndarray]:
    if not isinstance(value, Mapping):
        raise FrameError("must be an object mapping keypoint names to coordinates", source=src, field=fld)
    out = {}
    for k, v in value.items():
        if k not in KEYPOINT_NAMES:
            raise FrameError(
                f"unknown keypoint '{k}' (valid: {', '.join(KEYPOINT_NAMES)})", source=src, field=fld
            )
        out[k] = _vector(v, dim, src, f"{fld}.{k}")
    return out


def _fruit_map(data: Mapping, key: str, src: str, fld: str, positive: bool = False) -> dict[str, float]:
    """``data[key]``, an optional object mapping fruit letters to numbers, validated."""
    value = data.get(key) or {}
    if not isinstance(value, Mapping):
        raise FrameError("must be an object", source=src, field=f"{fld}.{key}")
    for k in value:
        if k not in FRUIT_NAMES:
            raise FrameError(f"'{k}' is not a fruit ({', '.join(FRUIT_NAMES)})", source=src, field=f"{fld}.{key}")
    return {k: _number(v, src, f"{fld}.{key}.{k}", positive=positive) for k, v in value.items()}


def bunch_from_json(data: Any, src: str, fld: str, *, detection: bool = False) -> Bunch:
    if not isinstance(data, Mapping):
        raise FrameError("must be an object", source=src, field=fld)
    for name in ("bbox2d", "bbox3d", "kpts2d", "kpts3d", "visibility"):
        if name not in data:
            raise FrameError("missing", source=src, field=f"{fld}.{name}")
    kw: dict[str, Any] = {
        "bbox2d": _vector(data["bbox2d"], 4, src, f"{fld}.bbox2d"),
        "bbox3d": _vector(data["bbox3d"], 6, src, f"{fld}.bbox3d"),
        "kpts2d": _points(data["kpts2d"], 2, src, f"{fld}.kpts2d"),
        "kpts3d": _points(data["kpts3d"], 3, src, f"{fld}.kpts3d"),
    }
    vis = data["visibility"]
    if not isinstance(vis, Mapping):
        raise FrameError("must be an object", source=src, field=f"{fld}.visibility")
    for k, v in vis.items():
        if k not in KEYPOINT_NAMES:
            raise FrameError(
                f"unknown keypoint '{k}' (valid: {', '.join(KEYPOINT_NAMES)})", source=src, field=f"{fld}.visibility"
            )
        if v not in VISIBILITIES:
            raise FrameError(
                f"'{v}' is not valid (valid: {', '.join(VISIBILITIES)})",
                source=src,
                field=f"{fld}.visibility.{k}",
            )
    kw["visibility"] = dict(vis)
    kw["fruit_radius"] = _fruit_map(data, "fruit_radius", src, fld, positive=True)
    ripe = data.get("ripeness")
    if ripe is not None:
        kw["ripeness"] = _number(ripe, src, f"{fld}.ripeness")
        if not 0.0 <= kw["ripeness"] <= 1.0:
            raise FrameError(f"must lie in [0, 1], got {kw['ripeness']}", source=src, field=f"{fld}.ripeness")
    kw["fruit_ripeness"] = _fruit_map(data, "fruit_ripeness", src, fld)
    if not detection:
        return Bunch(**kw)
    conf = data.get("confidence") or {}
    method = data.get("method3d") or {}
    ripe_sigma = data.get("ripeness_sigma")
    source = data.get("source", "geometric")
    if source not in ("tpmv2", "geometric", "labels"):
        raise FrameError(f"'{source}' is not valid (valid: tpmv2, geometric, labels)", source=src, field=f"{fld}.source")
    return Detection(
        **kw,
        score=_number(data.get("score", 0.0), src, f"{fld}.score"),
        source=source,
        confidence={k: _number(v, src, f"{fld}.confidence.{k}") for k, v in conf.items()},
        method3d={str(k): str(v) for k, v in method.items()},
        ripeness_sigma=None if ripe_sigma is None else _number(ripe_sigma, src, f"{fld}.ripeness_sigma"),
        fruit_axis=_points(data.get("fruit_axis") or {}, 3, src, f"{fld}.fruit_axis"),
        sigma3d=_sigmas(data.get("sigma3d") or {}, src, f"{fld}.sigma3d"),
    )


def _sigmas(value: Any, src: str, fld: str) -> dict[str, float]:
    if not isinstance(value, Mapping):
        raise FrameError("must be an object mapping keypoint names to 1-sigma [m]", source=src, field=fld)
    for k in value:
        if k not in KEYPOINT_NAMES:
            raise FrameError(f"unknown keypoint '{k}' (valid: {', '.join(KEYPOINT_NAMES)})", source=src, field=fld)
    out = {k: _number(v, src, f"{fld}.{k}") for k, v in value.items()}
    for k, v in out.items():
        if v < 0:
            raise FrameError(f"must be >= 0 [m], got {v}", source=src, field=f"{fld}.{k}")
    return out


def labels_to_json(labels: Labels) -> dict[str, Any]:
    return {"bunches": [bunch_to_json(b) for b in labels.bunches]}


def labels_from_json(data: Any, src: str) -> Labels:
    if not isinstance(data, Mapping) or not isinstance(data.get("bunches"), list):
        raise FrameError("must be an object with a list 'bunches'", source=src, field="bunches")
    return Labels(tuple(bunch_from_json(b, src, f"bunches[{i}]") for i, b in enumerate(data["bunches"])))


def detections_to_json(detections: tuple[Detection, ...] | list[Detection], **extra: Any) -> dict[str, Any]:
    return {**extra, "bunches": [bunch_to_json(d) for d in detections]}


def detections_from_json(data: Any, src: str) -> tuple[Detection, ...]:
    if not isinstance(data, Mapping) or not isinstance(data.get("bunches"), list):
        raise FrameError("must be an object with a list 'bunches'", source=src, field="bunches")
    return tuple(
        bunch_from_json(b, src, f"bunches[{i}]", detection=True)  # type: ignore[misc]
        for i, b in enumerate(data["bunches"])
    )


# ---------------------------------------------------------------------------------------------
# scene.json


def scene_to_json(scene: SceneGeometry) -> dict[str, Any]:
    return {
        "primitives": [
            {
                "name": p.name,
                "kind": p.kind,
                "T_base_prim": np.asarray(p.T_base_prim).tolist(),
                "size": [float(s) for s in p.size],
                "part": p.part,
                "bunch": p.bunch,
                "plant": p.plant,
            }
            for p in scene.primitives
        ]
    }


_SIZE_LEN = {"sphere": 1, "capsule": 2, "cylinder": 2, "ellipsoid": 3, "box": 3}


PARTS = ("stem", "peduncle", "subpeduncle", "fruit", "calyx", "leaf", "wire", "background")


def _integer(value: Any, src: str, fld: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise FrameError(f"must be an integer, got {value!r}", source=src, field=fld)
    return value


def _part(value: Any, src: str, fld: str) -> str:
    if value not in PARTS:
        raise FrameError(f"{value!r} is not valid (valid: {', '.join(PARTS)})", source=src, field=fld)
    return value


def primitives_from_json(
    data: Any, src: str, fld: str, *, parts: tuple[str, ...] | None = PARTS, default_name: str = "prim"
) -> tuple[Primitive, ...]:
    """A JSON list of primitives (as :func:`scene_to_json` writes them) -> Primitives.

    The one primitive parser: scene.json and plan.json (the viewer) both use it. ``parts`` are
    the valid part names (``None``: any string, e.g. a plan's ``tool`` primitives). Raises
    FrameError naming ``src`` and the field.
    """
    if not isinstance(data, list):
        raise FrameError("must be a list of primitives", source=src, field=fld)
    prims = []
    for i, p in enumerate(data):
        f = f"{fld}[{i}]"
        if not isinstance(p, Mapping):
            raise FrameError("must be an object", source=src, field=f)
        kind = p.get("kind")
        if kind not in PRIMITIVE_KINDS:
            raise FrameError(f"{kind!r} is not valid (valid: {', '.join(PRIMITIVE_KINDS)})", source=src, field=f"{f}.kind")
        size = _vector(p.get("size"), _SIZE_LEN[kind], src, f"{f}.size")
        if np.any(size <= 0):
            raise FrameError("sizes must be > 0", source=src, field=f"{f}.size")
        part = p.get("part", "background")
        prims.append(
            Primitive(
                name=str(p.get("name", f"{default_name}{i}")),
                kind=kind,
                T_base_prim=rigid_transform(p.get("T_base_prim"), src, f"{f}.T_base_prim"),
                size=tuple(float(s) for s in size),
                part=_part(part, src, f"{f}.part") if parts is not None else str(part),
                bunch=_integer(p.get("bunch", -1), src, f"{f}.bunch"),
                plant=_integer(p.get("plant", 0), src, f"{f}.plant"),
            )
        )
    return tuple(prims)


def scene_from_json(data: Any, src: str) -> SceneGeometry:
    if not isinstance(data, Mapping) or not isinstance(data.get("primitives"), list):
        raise FrameError("must be an object with a list 'primitives'", source=src, field="primitives")
    return SceneGeometry(primitives_from_json(data["primitives"], src, "primitives"))


# ---------------------------------------------------------------------------------------------
# images and whole frames


def _read_png(path: Path) -> np.ndarray:
    if not path.exists():
        raise FrameError("file not found", source=str(path))
    try:
        with Image.open(path) as im:
            im.load()
            if im.format != "PNG":
                raise FrameError(f"must be a PNG, got {im.format}", source=str(path))
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                return np.array(im, dtype=np.int64)
            if im.mode in ("RGB", "RGBA", "P", "L"):
                return np.array(im.convert("RGB") if im.mode != "L" else im)
            raise FrameError(f"unsupported PNG mode {im.mode}", source=str(path))
    except FrameError:
        raise
    except Exception as e:  # PIL raises many types for corrupt or truncated files
        raise FrameError(f"corrupt or truncated PNG ({type(e).__name__}: {e})", source=str(path)) from None


def read_frame(folder: str | Path, *, labels: bool = True, scene: bool | None = None) -> Frame:
    """Read and validate a frame folder; ``labels.json`` with ``labels`` and ``scene.json`` with
    ``scene`` (default: as ``labels``), where present: a plan from perception reads neither."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FrameError("not a frame folder (expected rgb.png, depth.png, camera.json)", source=str(folder))
    cam_path = folder / "camera.json"
    camera, T = camera_from_json(read_json(cam_path), str(cam_path))
    rgb = _read_png(folder / "rgb.png")
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise FrameError(f"must be 8-bit RGB, got shape {rgb.shape} dtype {rgb.dtype}", source=str(folder / "rgb.png"))
    raw = _read_png(folder / "depth.png")
    if raw.ndim != 2 or raw.dtype == np.uint8:
        raise FrameError(
            f"must be a 16-bit single-channel PNG (units of depth_scale), got shape {raw.shape} "
            f"dtype {raw.dtype}",
            source=str(folder / "depth.png"),
        )
    if rgb.shape[:2] != raw.shape:
        raise FrameError(
            f"rgb.png is {rgb.shape[1]}x{rgb.shape[0]} but depth.png is {raw.shape[1]}x{raw.shape[0]}; "
            "they must be aligned and the same size",
            source=str(folder),
        )
    if (camera.width, camera.height) != (raw.shape[1], raw.shape[0]):
        raise FrameError(
            f"says {camera.width}x{camera.height} but the images are {raw.shape[1]}x{raw.shape[0]}",
            source=str(cam_path),
            field="width/height",
        )
    depth = (np.clip(raw, 0, 65535).astype(np.float32) * np.float32(camera.depth_scale)).astype(np.float32)
    lab = scn = None
    if labels and (folder / "labels.json").exists():
        lab = labels_from_json(read_json(folder / "labels.json"), str(folder / "labels.json"))
    if (labels if scene is None else scene) and (folder / "scene.json").exists():
        scn = scene_from_json(read_json(folder / "scene.json"), str(folder / "scene.json"))
    return Frame(rgb=rgb, depth=depth, camera=camera, T_base_camera=T, labels=lab, scene=scn, path=folder)


def write_frame(folder: str | Path, frame: Frame) -> Path:
    """Write a frame folder (deterministic bytes for the same frame)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cam = frame.camera
    d = np.nan_to_num(np.asarray(frame.depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    raw = np.clip(np.round(d / cam.depth_scale), 0, 65535).astype(np.uint16)
    _write_png(folder / "rgb.png", Image.fromarray(np.asarray(frame.rgb, dtype=np.uint8), "RGB"))
    _write_png(folder / "depth.png", Image.fromarray(raw))
    write_json(folder / "camera.json", camera_to_json(cam, frame.T_base_camera))
    if frame.labels is not None:
        write_json(folder / "labels.json", labels_to_json(frame.labels))
    if frame.scene is not None:
        write_json(folder / "scene.json", scene_to_json(frame.scene))
    return folder


def _write_png(path: Path, im: Image.Image) -> None:
    import io as _io

    buf = _io.BytesIO()
    im.save(buf, format="PNG", compress_level=1)
    write_atomic(path, buf.getvalue())
