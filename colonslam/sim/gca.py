"""CT-derived colons: surface meshes + a midline path, e.g. the Edinburgh Gut Cell Atlas model
EdinGCA_3D_00020 (CC BY 4.0, "Edinburgh GCA Inflated-Gut CT Atlas", Gut Cell Atlas project).

The GCA files are in voxel units: ASCII VTK POLYDATA surfaces (one per landmark-bounded region),
a midline path JSON (``{"n": N, "points": [[x, y, z], ...]}``) and, beside each surface, a
``-map.jsn`` list giving each vertex's midline point. The model JSON (one folder up from
``Paths/``) holds the voxel size in mm and the landmarks' midline positions. Any other mesh
(VTK or PLY, in mm) with a midline JSON works too: vertices are then assigned to their nearest
midline point.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from colonslam.errors import SequenceError
from colonslam.io.jsonfile import read_json
from colonslam.sim.anatomy import SEGMENTS, Centreline, Landmark
from colonslam.sim.config import SimulationConfig
from colonslam.sim.geometry import parallel_transport_frames, resample_by_arclength, smooth_polyline
from colonslam.sim.mesh import TriangleSurface

GCA_CREDIT = ("EdinGCA_3D_00020, Edinburgh GCA Inflated-Gut CT Atlas (Helmsley Gut Cell Atlas project), "
              "CC BY 4.0")


def read_vtk_polydata(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and triangles (M, 3) of a legacy ASCII VTK POLYDATA file."""
    try:
        tokens = path.read_text(encoding="ascii", errors="strict").split()
    except (OSError, UnicodeDecodeError) as exc:
        raise SequenceError(path, f"cannot read VTK file ({exc})") from None
    try:
        if "POLYDATA" not in tokens[:40]:
            raise ValueError("not an ASCII POLYDATA file")
        i = tokens.index("POINTS")
        n = int(tokens[i + 1])
        vertices = np.asarray(tokens[i + 3: i + 3 + 3 * n], float).reshape(n, 3)
        j = tokens.index("POLYGONS", i + 3 + 3 * n)
        m, total = int(tokens[j + 1]), int(tokens[j + 2])
        flat = np.asarray(tokens[j + 3: j + 3 + total], np.int64)
    except (ValueError, IndexError) as exc:
        raise SequenceError(path, f"malformed VTK POLYDATA ({exc})") from None
    faces, k = [], 0
    for _ in range(m):
        count = flat[k]
        poly = flat[k + 1: k + 1 + count]
        faces += [(poly[0], poly[a], poly[a + 1]) for a in range(1, count - 1)]
        k += count + 1
    faces = np.asarray(faces, np.int64)
    if len(faces) == 0 or faces.max() >= n or faces.min() < 0:
        raise SequenceError(path, "VTK polygons reference missing points")
    return vertices, faces


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if not path.is_file():
        raise SequenceError(path, "mesh file does not exist")
    if path.suffix.lower() == ".vtk":
        return read_vtk_polydata(path)
    if path.suffix.lower() in (".ply", ".obj", ".stl", ".off"):
        import trimesh

        try:
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types on broken files
            raise SequenceError(path, f"cannot read mesh ({exc})") from None
        return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
    raise SequenceError(path, "unsupported mesh format (use .vtk or .ply)")


def read_midline(path: Path) -> np.ndarray:
    data = read_json(path, SequenceError, "JSON for a centreline", "centreline file",
                     missing="centreline file does not exist")
    try:
        points = np.asarray(data["points"] if isinstance(data, dict) else data, float)
    except (KeyError, TypeError, ValueError) as exc:
        raise SequenceError(path, f"centreline must be JSON with a list of [x, y, z] points ({exc})") from None
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 10:
        raise SequenceError(path, "centreline needs at least 10 points of 3 coordinates")
    return points


def find_model_json(centerline: Path) -> dict | None:
    """The GCA model description (voxel size, landmarks), looked for one and two folders up."""
    for folder in (centerline.parent.parent, centerline.parent):
        for candidate in sorted(folder.glob("*.json")):
            try:
                data = json.loads(candidate.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError, UnicodeDecodeError):
                continue
            if isinstance(data, dict) and "model_objects" in data:
                return data
    return None


def _voxel_size(model: dict | None) -> np.ndarray:
    for obj in (model or {}).get("model_objects", []):
        if "voxel_size" in obj:
            return np.asarray(obj["voxel_size"], float)
    return np.ones(3)


def _landmark_index(model: dict | None) -> dict[str, int]:
    out = {}
    for lm in (model or {}).get("landmarks", []):
        name = lm.get("anatomy", [{}])[0].get("abbreviated_name")
        if name and lm.get("position"):
            out[name] = int(lm["position"][0])
    return out


def _vertex_map(mesh: Path, model: dict | None, count: int) -> np.ndarray | None:
    names = [mesh.with_name(mesh.stem + "-map.jsn")]
    for obj in (model or {}).get("model_objects", []):
        if obj.get("filename") == mesh.name and obj.get("map_filename"):
            names.insert(0, mesh.with_name(obj["map_filename"]))
    for name in names:
        if name.is_file():
            try:
                values = np.asarray(read_json(name, SequenceError, "JSON for a vertex map", "vertex map"), np.int64)
            except (TypeError, ValueError, OverflowError) as exc:
                raise SequenceError(name, f"a vertex map must be a JSON list of vertex indices ({exc})") from None
            if values.ndim != 1:
                raise SequenceError(name, "a vertex map must be a JSON list of vertex indices")
            if len(values) == count:
                return values
    return None


def laplacian_smooth(values: np.ndarray, faces: np.ndarray, iterations: int, weight: float = 0.5) -> np.ndarray:
    """Move each vertex value toward the mean of its mesh neighbours."""
    a = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]])
    b = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]])
    n = len(values)
    count = np.maximum(np.bincount(a, minlength=n), 1)[:, None]
    out = values.astype(float).copy()
    for _ in range(iterations):
        mean = np.stack([np.bincount(a, weights=out[b, k], minlength=n) for k in range(out.shape[1])], 1) / count
        out += weight * (mean - out)
    return out


def load_ct_world(meshes: list[Path], centerline: Path, config: SimulationConfig, seed: int):
    from colonslam.sim.simulate import World, stream

    model = find_model_json(centerline)
    voxel = _voxel_size(model)
    path_points = read_midline(centerline) * voxel
    seg = np.linalg.norm(np.diff(path_points, axis=0), axis=1)
    vertices, faces, index = [], [], []
    offset = 0
    for mesh in meshes:
        v, f = read_mesh(mesh)
        mapping = _vertex_map(mesh, model, len(v))
        vertices.append(v * voxel)
        faces.append(f + offset)
        index.append(mapping if mapping is not None else np.full(len(v), -1))
        offset += len(v)
    vertices, faces, index = np.concatenate(vertices), np.concatenate(faces), np.concatenate(index)
    # the regions' surfaces share their boundary points: weld them so smoothing opens no cracks
    _, first, inverse = np.unique(np.round(vertices, 4), axis=0, return_index=True, return_inverse=True)
    vertices, index, faces = vertices[first], index[first], inverse.reshape(-1)[faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    import open3d as o3d

    missing = np.flatnonzero(index < 0)  # no GCA map: nearest midline point
    for chunk in np.array_split(missing, max(1, len(missing) // 2000)) if len(missing) else []:
        d = np.linalg.norm(vertices[chunk, None, :] - path_points[None, ::2, :], axis=2)
        index[chunk] = 2 * np.argmin(d, axis=1)
    index = np.clip(index, 0, len(path_points) - 1)

    step = config.anatomy.ring_step_mm
    smooth = smooth_polyline(path_points, 8.0 / max(float(np.median(seg)), 1e-3))  # ~8 mm: a scope, not a voxel path
    points, s = resample_by_arclength(smooth, step)
    tangent, n1, n2 = parallel_transport_frames(points)
    smooth_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(smooth, axis=0), axis=1))])
    vertex_s = np.interp(smooth_s[index], [0, smooth_s[-1]], [0, s[-1]])
    # nearest-midline assignments jump where the wall is concave; texture needs a smooth s, and the
    # voxel staircase of a CT segmentation would glitter under the endoscope's light
    vertex_s = laplacian_smooth(vertex_s[:, None], faces, 40)[:, 0]
    vertices = laplacian_smooth(vertices, faces, 6)
    marks = _landmark_index(model)
    at = lambda name, default: float(np.interp(smooth_s[marks[name]], [0, smooth_s[-1]], [0, s[-1]])) \
        if name in marks else default * s[-1]
    sf, hf, icv = at("SF", 0.56), at("HF", 0.84), at("ICVc", 0.95)
    ends = [130.0, at("DSJ", 0.32), sf - 40, sf + 40, hf - 30, hf + 30, icv, float(s[-1])]
    segments = [(name, float(a), float(b)) for name, a, b in zip(SEGMENTS, [0.0] + ends[:-1], ends)]
    line = Centreline(s=s, points=points, tangent=tangent, n1=n1, n2=n2, segments=segments)

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    clearance = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy().astype(float)
    line.clearance = np.minimum(clearance, smooth_polyline(clearance[:, None], 5.0)[:, 0])
    i = line.index(vertex_s)
    rel = vertices - points[i]
    theta = np.mod(np.arctan2(np.sum(rel * n2[i], axis=1), np.sum(rel * n1[i], axis=1)), 2 * np.pi)
    surface = TriangleSurface(vertices, faces, vertex_s, theta, line)

    rng = stream(seed, "anatomy")
    ao = at("AO", 0.985)
    landmarks = [Landmark("ileocecal_valve", icv, float(rng.uniform(0, 2 * np.pi)), 9.0, 0.0),
                 Landmark("appendiceal_orifice", ao, float(rng.uniform(0, 2 * np.pi)), 3.0, 0.0)]
    for _ in range(config.anatomy.num_polyps):
        landmarks.append(Landmark("polyp", float(rng.uniform(200, icv - 50)), float(rng.uniform(0, 2 * np.pi)),
                                  float(rng.uniform(2.5, 5.0)), 0.0))
    deepest = min(ao - 25.0, s[-1] - 30.0)
    source = f"CT mesh {', '.join(m.name for m in meshes)}"
    if model is not None and "EdinGCA" in str(model.get("json_filename", "")):
        source += f" ({GCA_CREDIT})"
    return World(surface=surface, centreline=line, landmarks=landmarks, deepest_mm=float(deepest), source=source)
