"""Ground-truth renders of the textured Bitterli living room (trimesh + embree ray casting).

The scene folder (``scene.xml``, ``materials_derived.json``, ``meshes/*.ply``,
``textures/*.png``) lies outside the repository, in ``../shared/data/bitterli_living_room``
(or ``$PANOIMAGER_MESH_ROOT``); :func:`mesh_scene_available` says whether it is there.
``trimesh`` (with ``embreex``) is an optional extra, imported only when a scene is loaded.

The scene file is y-up (Mitsuba); it is turned into the package's z-up world
(x forward, y left) by :data:`WORLD_FROM_SCENE`. Colour is view independent
(Lambertian): albedo (PNG texture through the mesh UVs with mip-mapping, or the
material colour plus a faint band-limited procedural detail) times a fixed
ambient + directional shading. Depth is exact ray depth (0 where nothing is hit).
"""

from __future__ import annotations

import functools
import json
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import BackendUnavailableError, InputError
from panoimager_ros.synthetic.render import Tracer, erp_render, pinhole_render
from panoimager_ros.synthetic.scenes import SceneCapture, panoramas_from_poses
from panoimager_ros.synthetic.textures import RectLayer, layers_delta
from panoimager_ros.synthetic.trajectories import CAMERA_HEIGHT, TrajectoryKind, held_out_poses, make_trajectory

# z-up world (x fwd, y left, z up) from the scene's y-up frame: x_w = x_s, y_w = -z_s, z_w = y_s
WORLD_FROM_SCENE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
DEFAULT_ROOT = Path(os.environ.get(
    "PANOIMAGER_MESH_ROOT", Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bitterli_living_room"))
MESH_CENTER = (3.2, 1.7, CAMERA_HEIGHT)  # free point of the living room (world, metres) the trajectories circle
LIGHT_DIR = np.array([0.35, 0.25, 0.9]) / np.linalg.norm([0.35, 0.25, 0.9])  # world direction to the light
AMBIENT = 0.6  # shading = AMBIENT + (1 - AMBIENT) * |n . l|
BACKGROUND = 0.5  # grey of rays that leave the scene
DETAIL_LAYERS = (RectLayer(0.3, 0.08), RectLayer(0.1, 0.1, grey=True), RectLayer(0.033, 0.08, grey=True))


@dataclass
class MeshMaterial:
    """One material of the mesh scene."""

    name: str  # material name in materials_derived.json
    albedo_srgb: np.ndarray  # (3,) float display colour in [0, 1]
    texture: int | None = None  # index into MeshScene.textures, or None


@dataclass
class MeshScene:
    """The loaded living room, in the z-up world frame."""

    mesh: Any  # trimesh.Trimesh of every instance, world frame
    embree: Any  # embreex scene of ``mesh``, vertices shifted by -``shift``
    shift: np.ndarray  # (3,) world offset subtracted before float32 ray queries (precision)
    face_normal: np.ndarray  # (F, 3) float64 unit normals, world frame
    face_v0: np.ndarray  # (F, 3) float64 first corner of each face, world frame
    face_material: np.ndarray  # (F,) int index into ``materials``
    face_uv: np.ndarray  # (F, 3, 2) float32 per-corner texture coordinates (0 where absent)
    face_texel_scale: np.ndarray  # (F,) float: UV units per metre on each face
    materials: list[MeshMaterial]  # per material
    textures: list[list[np.ndarray]]  # per texture, mip pyramid of (h, w, 3) float32 sRGB in [0, 1]
    seed: int = 0  # procedural detail seed

    def tracer(self) -> Tracer:
        """This scene's tracer (scenes.scene_tracer asks for it)."""
        return mesh_tracer(self)


def mesh_scene_available(root: Path | str = DEFAULT_ROOT) -> bool:
    """True when the scene files are present and trimesh + embreex import."""
    r = Path(root)
    if not ((r / "scene.xml").is_file() and (r / "materials_derived.json").is_file() and (r / "meshes").is_dir()):
        return False
    try:
        import embreex  # noqa: F401
        import trimesh  # noqa: F401
    except ImportError:
        return False
    return True


def _parse_instances(root: Path) -> list[tuple[str, np.ndarray, str | None]]:
    """(mesh file, scene_from_mesh (4, 4), texture file or None) per distinct mesh instance."""
    tree = ET.parse(root / "scene.xml")
    seen: set[tuple[str, bytes]] = set()
    out = []
    for node in tree.getroot().iter("mesh"):
        fn = node.find("string[@name='filename']")
        if fn is None:
            continue
        mat = node.find("transform/matrix")
        m = np.eye(4) if mat is None else np.array([float(x) for x in mat.get("value", "").split()]).reshape(4, 4)
        key = (fn.get("value", ""), m.tobytes())
        if key in seen:  # the file lists some instances twice
            continue
        seen.add(key)
        tex = node.find("bsdf/texture/string[@name='filename']")
        out.append((key[0], m, None if tex is None else tex.get("value")))
    return out


def _mip_pyramid(path: Path) -> list[np.ndarray]:
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"texture {path}", "expected a readable PNG")
    levels = [cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0]
    while min(levels[-1].shape[:2]) > 4:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _material(name: str, spec: Any, root: Path, textures: list[list[np.ndarray]],
              tex_index: dict[str, int]) -> MeshMaterial:
    if isinstance(spec, str):  # a texture file
        if spec not in tex_index:
            tex_index[spec] = len(textures)
            textures.append(_mip_pyramid(root / spec))
        mean = textures[tex_index[spec]][-1].reshape(-1, 3).mean(0)
        return MeshMaterial(name, mean, tex_index[spec])
    lin = np.clip(np.asarray(spec, dtype=np.float64).reshape(3), 0.0, 1.0)
    return MeshMaterial(name, lin ** (1.0 / 2.2))


@functools.lru_cache(maxsize=2)
def _load_cached(root_str: str, seed: int) -> MeshScene:
    try:
        import trimesh
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError as exc:
        raise BackendUnavailableError("mesh_scene", f"trimesh with embreex is needed ({exc})") from exc
    root = Path(root_str)
    spec = json.loads((root / "materials_derived.json").read_text())
    textures: list[list[np.ndarray]] = []
    tex_index: dict[str, int] = {}
    materials: list[MeshMaterial] = []
    mat_index: dict[str, int] = {}
    verts, faces, uvs, fmat = [], [], [], []
    n_verts = 0
    for fname, scene_from_mesh, tex in _parse_instances(root):
        mname = spec["mesh_to_material"].get(fname, "unknown")
        if mname not in mat_index:
            mat_index[mname] = len(materials)
            materials.append(_material(mname, tex or spec["materials"].get(mname, [0.5, 0.5, 0.5]), root,
                                       textures, tex_index))
        m = trimesh.load(root / fname, process=False, force="mesh")
        v = np.asarray(m.vertices, dtype=np.float64) @ scene_from_mesh[:3, :3].T + scene_from_mesh[:3, 3]
        uv = getattr(m.visual, "uv", None)
        uv = np.zeros((len(v), 2)) if uv is None else np.asarray(uv, dtype=np.float64)
        verts.append(v @ WORLD_FROM_SCENE.T)
        faces.append(np.asarray(m.faces, dtype=np.int64) + n_verts)
        uvs.append(uv)
        fmat.append(np.full(len(m.faces), mat_index[mname], dtype=np.int64))
        n_verts += len(v)
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    face_uv = np.concatenate(uvs)[mesh.faces].astype(np.float32)
    e1, e2 = face_uv[:, 1] - face_uv[:, 0], face_uv[:, 2] - face_uv[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    scale = np.sqrt(uv_area / np.maximum(mesh.area_faces, 1e-12))
    shift = np.asarray(mesh.vertices).mean(axis=0)
    embree = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=embree, vertices=(np.asarray(mesh.vertices) - shift).astype(np.float32),
                 indices=np.asarray(mesh.faces, dtype=np.int32))
    return MeshScene(mesh=mesh, embree=embree, shift=shift,
                     face_normal=np.asarray(mesh.face_normals, dtype=np.float64),
                     face_v0=np.asarray(mesh.vertices)[np.asarray(mesh.faces)[:, 0]],
                     face_material=np.concatenate(fmat),
                     face_uv=face_uv, face_texel_scale=scale, materials=materials, textures=textures, seed=seed)


def load_mesh_scene(root: Path | str = DEFAULT_ROOT, seed: int = 0) -> MeshScene:
    """Load (and cache) the living room; InputError when the folder is incomplete."""
    if not mesh_scene_available(root):
        raise InputError(f"mesh scene {root}", "expected scene.xml, materials_derived.json and meshes/ "
                                               "(and trimesh + embreex installed)")
    return _load_cached(str(Path(root).resolve()), seed)


def _bilinear_wrap(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear sample (N, 3) of an (h, w, 3) image at pixel coords x, y (N,), wrapping both ways."""
    h, w = img.shape[:2]
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0i, y0i = x0.astype(np.int64) % w, y0.astype(np.int64) % h
    x1i, y1i = (x0i + 1) % w, (y0i + 1) % h
    top = img[y0i, x0i] * (1 - fx) + img[y0i, x1i] * fx
    bot = img[y1i, x0i] * (1 - fx) + img[y1i, x1i] * fx
    return top * (1 - fy) + bot * fy


def _sample_texture(pyr: list[np.ndarray], uv: np.ndarray, texel_footprint: np.ndarray) -> np.ndarray:
    """Mip-mapped sample (N, 3): level picked so one level-texel spans about one footprint."""
    level = np.clip(np.floor(np.log2(np.maximum(texel_footprint, 1.0))), 0, len(pyr) - 1).astype(np.int64)
    out = np.zeros((len(uv), 3), dtype=np.float32)
    for lv in np.unique(level):
        sel = level == lv
        img = pyr[lv]
        h, w = img.shape[:2]
        out[sel] = _bilinear_wrap(img, uv[sel, 0] * w - 0.5, (1.0 - uv[sel, 1]) * h - 0.5)
    return out


def _shade(scene: MeshScene, tri: np.ndarray, bary: np.ndarray, loc: np.ndarray, dirs: np.ndarray,
           footprint: np.ndarray) -> np.ndarray:
    """RGB (N, 3) of hits on triangles ``tri`` (N,) at barycentrics ``bary`` (N, 3), world points ``loc`` (N, 3)."""
    normals = scene.face_normal[tri]
    cos_inc = np.abs(np.einsum("ij,ij->i", normals, dirs))
    fp = footprint / np.maximum(cos_inc, 0.2)
    mat = scene.face_material[tri]
    rgb = np.stack([scene.materials[m].albedo_srgb for m in range(len(scene.materials))])[mat].astype(np.float32)
    tex_of = np.array([-1 if m.texture is None else m.texture for m in scene.materials])[mat]
    if np.any(tex_of >= 0):
        uv = np.einsum("ij,ijk->ik", bary[tex_of >= 0], scene.face_uv[tri[tex_of >= 0]])
        for ti in np.unique(tex_of[tex_of >= 0]):
            sel = tex_of == ti
            pyr = scene.textures[ti]
            texel_fp = fp[sel] * scene.face_texel_scale[tri[sel]] * max(pyr[0].shape[:2])
            rgb[sel] = _sample_texture(pyr, uv[tex_of[tex_of >= 0] == ti], texel_fp)
    plain = tex_of < 0
    axis = np.argmax(np.abs(normals), axis=1)
    uv_axes = np.array([[1, 2], [0, 2], [0, 1]])[axis]
    uv_m = np.take_along_axis(loc, uv_axes, axis=1)
    rgb[plain] += layers_delta(mat[plain] * 3 + axis[plain], uv_m[plain], fp[plain], scene.seed, DETAIL_LAYERS)
    shading = AMBIENT + (1.0 - AMBIENT) * np.abs(normals @ LIGHT_DIR)
    return np.clip(rgb * shading[:, None].astype(np.float32), 0.0, 1.0)


def mesh_tracer(scene: MeshScene) -> Tracer:
    """Tracer (see :mod:`panoimager_ros.synthetic.render`) of the mesh scene."""

    def trace(origin: np.ndarray, dirs: np.ndarray, pixel_angle: np.ndarray,
              shade: bool) -> tuple[np.ndarray, np.ndarray | None]:
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        n = len(dirs)
        res = scene.embree.run(np.broadcast_to(o - scene.shift, (n, 3)).astype(np.float32),
                               np.asarray(dirs, dtype=np.float32), output=1)
        ray = np.nonzero(np.asarray(res["primID"]) >= 0)[0]
        tri = np.asarray(res["primID"])[ray].astype(np.int64)
        # exact (float64) ray / triangle-plane distance of the hit embree found in float32
        nrm = scene.face_normal[tri]
        v0 = scene.face_v0[tri]
        den = np.einsum("ij,ij->i", nrm, dirs[ray])
        t_f32 = np.asarray(res["tfar"])[ray].astype(np.float64)
        t_exact = np.einsum("ij,ij->i", nrm, v0 - o) / np.where(np.abs(den) > 1e-9, den, 1.0)
        t = np.full(n, np.inf)
        t[ray] = np.where((np.abs(den) > 1e-9) & (np.abs(t_exact - t_f32) < 1e-3), t_exact, t_f32)
        if not shade:
            return t, None
        rgb = np.full((n, 3), BACKGROUND, dtype=np.float32)
        if len(ray):
            u, v = np.asarray(res["u"])[ray], np.asarray(res["v"])[ray]
            bary = np.stack([1.0 - u - v, u, v], axis=1).astype(np.float64)
            loc = o + t[ray, None] * dirs[ray]
            rgb[ray] = _shade(scene, tri, bary, loc, dirs[ray], t[ray] * pixel_angle[ray])
        return t, rgb

    return trace


def render_erp(scene: MeshScene, world_from_cam: np.ndarray, height: int, width: int,
               supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """ERP render: (rgb (H, W, 3) uint8, ray depth (H, W) float32 metres, 0 = miss)."""
    return erp_render(mesh_tracer(scene), world_from_cam, height, width, supersample)


def render_pinhole(scene: MeshScene, cam_from_world: np.ndarray, K: np.ndarray, height: int, width: int,
                   supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole render with K (3, 3): (rgb (H, W, 3) uint8, z-depth (H, W) float32, 0 = miss)."""
    return pinhole_render(mesh_tracer(scene), cam_from_world, K, height, width, supersample)


def clearance(scene: MeshScene, point: np.ndarray, num_dirs: int = 200) -> float:
    """Distance to the nearest surface along ``num_dirs`` spread rays; -1 when most rays escape (outside).

    A few escaping rays (through the open windows) are ignored.
    """
    i = np.arange(num_dirs) + 0.5
    z = 1.0 - 2.0 * i / num_dirs
    phi = np.pi * (1.0 + 5**0.5) * i
    r = np.sqrt(1.0 - z * z)
    dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)  # Fibonacci sphere
    t, _ = mesh_tracer(scene)(np.asarray(point, dtype=np.float64), dirs, np.zeros(num_dirs), False)
    hit = np.isfinite(t)
    return -1.0 if hit.mean() < 0.8 else float(t[hit].min())


def make_mesh_capture(kind: TrajectoryKind, num_panos: int = 4, height: int = 256, seed: int = 0,
                      root: Path | str = DEFAULT_ROOT) -> SceneCapture:
    """Render ``num_panos`` ERP panoramas (2H x H) of the living room along a trajectory around MESH_CENTER."""
    if num_panos < 1 or height < 8:
        raise InputError("num_panos/height", f"expected >= 1 panorama and >= 8 rows, got {num_panos}, {height}")
    scene = load_mesh_scene(root, seed)
    poses = make_trajectory(kind, num=num_panos, seed=seed, center=MESH_CENTER)
    for i, p in enumerate(poses):
        if clearance(scene, p[:3, 3]) < 0.3:
            raise InputError(f"trajectory pose {i}", "expected a camera at least 0.3 m from every surface")
    panos = panoramas_from_poses(lambda p: render_erp(scene, p, height, 2 * height), poses)
    held = held_out_poses(poses, num=4, seed=seed, is_free=lambda x: clearance(scene, x, 64) > 0.3)
    return SceneCapture(name=f"living_room_{kind.name.lower()}", panoramas=panos, held_out=held, scene=scene)
