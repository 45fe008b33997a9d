"""The SfM baseline that motivates the paper: COLMAP (pycolmap, CPU) on sparse panoramas.

Modes (:class:`ColmapMode`):

* ``CHARTS`` — each panorama is cut into our perspective charts
  (:func:`panoimager_ros.geometry.charts.decompose`), written as images, then SIFT extraction,
  exhaustive matching and incremental mapping. With ``ColmapConfig.use_rig`` (default) the charts
  of one panorama form a COLMAP rig frame with the known rotations ``chart_from_pano`` and zero
  translation; without it every chart is an independent image.
* ``PANORAMA`` — ``pycolmap.panorama.reconstruct`` with its own 12 overlapping virtual cameras
  as a rig (pycolmap's panorama pipeline).
* ``SPHERICAL`` — ``pycolmap.panorama.reconstruct`` with COLMAP's native EQUIRECTANGULAR camera.

Pose conventions. COLMAP stores ``Image.cam_from_world()`` as a ``pycolmap.Rigid3d`` whose
rotation quaternion is ``quat_xyzw`` (Eigen order) in an OpenCV camera frame; this module reads it
only through ``Rigid3d.matrix()`` (3, 4) ``[R | t]`` so no quaternion order is involved. Each
panorama pose is recovered from its registered images as
``world_from_pano = inv(cam_from_world) @ [cam_from_pano | 0]`` — centre = mean of the image
centres, rotation = chordal mean (:func:`geometry.se3.average_rotations`). pycolmap's panorama
frame (``spherical_img_from_cam``: yaw = atan2(x, z), pitch = -atan2(y, |xz|), pixel centres at
+0.5) is the same as our ERP optical frame, so no extra rotation is needed for PANORAMA/SPHERICAL.
Intrinsics: our K has pixel centres at integer coordinates, COLMAP at +0.5, hence ``cx + 0.5``.

A panorama counts as registered when at least ``min_registered_images`` of its images are in the
largest reconstruction. Only the largest reconstruction is used (several models have unrelated
gauges). Poses are up to a similarity: compare with :func:`bench.metrics.ate` (Sim(3)).
"""

from __future__ import annotations

import contextlib
import enum
import shutil
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from panoimager_ros.core.errors import BackendUnavailableError, ConfigError, InputError
from panoimager_ros.core.types import Panorama
from panoimager_ros.eval.metrics import AteResult, ate
from panoimager_ros.geometry.charts import ChartConfig, chart_intrinsics, chart_rotations, decompose
from panoimager_ros.geometry.se3 import average_rotations, invert_pose, make_pose


class ColmapMode(enum.Enum):
    """How pycolmap sees a panorama."""

    CHARTS = "charts"  # our 18 perspective charts per panorama, SIFT + exhaustive + incremental
    PANORAMA = "panorama"  # pycolmap.panorama: its overlapping virtual-camera rig
    SPHERICAL = "spherical"  # pycolmap.panorama: native EQUIRECTANGULAR camera model


@dataclass
class ColmapConfig:
    """Options of the COLMAP baseline (COLMAP defaults unless named here)."""

    chart_size: int | None = None  # CHARTS: chart side in px; None = panorama width / 4 (native at 90 deg)
    chart_fov_deg: float = 90.0  # CHARTS: square chart field of view (deg)
    use_rig: bool = True  # CHARTS: charts of one panorama share a rig frame (known rotations, one centre)
    max_num_features: int = 8192  # SIFT features per image (COLMAP default 8192)
    num_threads: int = 2  # CPU threads for extraction, matching and mapping
    seed: int = 0  # COLMAP random seed (RANSAC), for repeatable runs
    min_registered_images: int = 1  # images of a panorama that must register for the panorama to count
    min_model_size: int = 2  # smallest reconstruction (registered frames) COLMAP keeps
    init_min_num_inliers: int = 100  # inliers of the initial pair (COLMAP default 100)
    quiet: bool = True  # silence COLMAP's glog output (only fatal messages)

    def __post_init__(self) -> None:
        if self.chart_size is not None and int(self.chart_size) < 16:
            raise ConfigError("colmap.chart_size", f"must be >= 16 px or None, got {self.chart_size}")
        if int(self.max_num_features) < 1:
            raise ConfigError("colmap.max_num_features", f"must be >= 1, got {self.max_num_features}")
        if int(self.num_threads) < 1:
            raise ConfigError("colmap.num_threads", f"must be >= 1, got {self.num_threads}")
        if int(self.min_registered_images) < 1:
            raise ConfigError("colmap.min_registered_images", f"must be >= 1, got {self.min_registered_images}")
        if int(self.min_model_size) < 2:
            raise ConfigError("colmap.min_model_size", f"must be >= 2, got {self.min_model_size}")


@dataclass
class ColmapResult:
    """What the baseline recovered; poses are in COLMAP's arbitrary similarity gauge."""

    mode: ColmapMode  # which pipeline ran
    registered_fraction: float  # registered panoramas / all panoramas, in [0, 1]
    world_from_cam: list[np.ndarray | None]  # per panorama (4, 4) world_from_cam (ERP optical), None if not registered
    num_points3d: int  # 3D points of the largest reconstruction
    time_s: float  # wall time of the whole run (writing images included)
    num_models: int = 0  # reconstructions COLMAP produced
    num_registered_images: int = 0  # registered images (charts / virtual cameras) of the largest model
    num_images: int = 0  # images given to COLMAP
    error: str | None = None  # why nothing was reconstructed, or None
    notes: list[str] = field(default_factory=list)  # non-fatal remarks

    @property
    def registered(self) -> list[bool]:
        """Per panorama: was it registered?"""
        return [p is not None for p in self.world_from_cam]


@dataclass
class RegisteredImage:
    """One registered COLMAP image, attributed to its panorama."""

    pano_index: int  # which panorama
    cam_from_world: np.ndarray  # (4, 4) COLMAP pose of the image (OpenCV frame)
    cam_from_pano: np.ndarray  # (3, 3) rotation of the image frame w.r.t. the panorama optical frame


def _pycolmap() -> Any:
    try:
        import pycolmap
    except ImportError as exc:  # pragma: no cover - pycolmap is a dependency of the bench
        raise BackendUnavailableError("colmap", f"pycolmap is not importable: {exc}") from exc
    return pycolmap


@contextlib.contextmanager
def _quiet_logging(quiet: bool) -> Iterator[None]:
    """Raise glog's minimum level to FATAL for the duration (restored afterwards)."""
    pycolmap = _pycolmap()
    old = pycolmap.logging.minloglevel
    if quiet:
        pycolmap.logging.minloglevel = int(pycolmap.logging.Level.FATAL.value)
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _pose_from_rigid(rigid: Any) -> np.ndarray:
    """pycolmap.Rigid3d -> (4, 4); read through matrix() (3, 4), never through the xyzw quaternion."""
    m = np.asarray(rigid.matrix(), dtype=np.float64)
    return make_pose(m[:, :3], m[:, 3])


def _pano_name(index: int) -> str:
    return f"pano_{index:03d}.png"


def _write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise InputError(str(path), "a writable image path")


def _check_panoramas(panoramas: list[Panorama]) -> None:
    if len(panoramas) < 2:
        raise InputError("panoramas", f"expected at least 2 panoramas for SfM, got {len(panoramas)}")
    shapes = {p.image.shape for p in panoramas}
    if len(shapes) != 1:
        raise InputError("panoramas", f"expected panoramas of one size, got shapes {sorted(shapes)}")
    for i, p in enumerate(panoramas):
        img = p.image
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.shape[1] != 2 * img.shape[0]:
            raise InputError(f"panorama {i}", f"expected (H, 2H, 3) uint8 RGB ERP, got {img.dtype} {img.shape}")


# ------------------------------------------------------------------ CHARTS

def _chart_config(panoramas: list[Panorama], cfg: ColmapConfig) -> ChartConfig:
    size = int(cfg.chart_size) if cfg.chart_size is not None else max(16, panoramas[0].image.shape[1] // 4)
    return ChartConfig(fov_deg=cfg.chart_fov_deg, size=size)


def _chart_prefix(chart_index: int) -> str:
    return f"chart{chart_index:02d}/"


def _write_charts(panoramas: list[Panorama], chart_cfg: ChartConfig, image_dir: Path) -> int:
    """Write chart j of panorama i as ``chartJJ/pano_III.png``; returns the image count."""
    count = 0
    for i, pano in enumerate(panoramas):
        for chart in decompose(pano.image, i, chart_cfg):
            _write_png(image_dir / (_chart_prefix(chart.chart_index) + _pano_name(i)), chart.image)
            count += 1
    return count


def _chart_rig_config(chart_cfg: ChartConfig) -> Any:
    """RigConfig: sensor j has cam_from_rig = chart_j_from_pano @ pano_from_chart_0, zero translation."""
    pycolmap = _pycolmap()
    pano_from_chart = chart_rotations(chart_cfg)  # (N, 3, 3)
    cams = []
    for j, r_pc in enumerate(pano_from_chart):
        rig_pose = None
        if j > 0:
            rel = r_pc.T @ pano_from_chart[0]  # chart_j_from_chart_0 (the rig frame is chart 0)
            rig_pose = pycolmap.Rigid3d(pycolmap.Rotation3d(rel), np.zeros((3, 1)))
        cams.append(pycolmap.RigConfigCamera(ref_sensor=j == 0, image_prefix=_chart_prefix(j), cam_from_rig=rig_pose))
    return pycolmap.RigConfig(cameras=cams)


def _extract_and_match(db: Path, image_dir: Path, chart_cfg: ChartConfig, cfg: ColmapConfig) -> None:
    pycolmap = _pycolmap()
    K = chart_intrinsics(chart_cfg)
    # COLMAP pixel centres sit at +0.5 (ours at integers).
    params = f"{K[0, 0]},{K[1, 1]},{K[0, 2] + 0.5},{K[1, 2] + 0.5}"
    reader = pycolmap.ImageReaderOptions(camera_model="PINHOLE", camera_params=params)
    extraction = pycolmap.FeatureExtractionOptions(use_gpu=False, num_threads=cfg.num_threads)
    extraction.sift.max_num_features = int(cfg.max_num_features)
    pycolmap.extract_features(db, image_dir, reader_options=reader, camera_mode=pycolmap.CameraMode.PER_FOLDER,
                              extraction_options=extraction)
    matching = pycolmap.FeatureMatchingOptions(use_gpu=False, num_threads=cfg.num_threads)
    if cfg.use_rig:
        with pycolmap.Database.open(db) as database:
            pycolmap.apply_rig_config([_chart_rig_config(chart_cfg)], database)
        matching.rig_verification = True
        matching.skip_image_pairs_in_same_frame = True  # same centre: no parallax inside a frame
    pycolmap.match_exhaustive(db, matching_options=matching)


def _mapping_options(cfg: ColmapConfig, fixed_intrinsics: bool) -> Any:
    pycolmap = _pycolmap()
    opts = pycolmap.IncrementalPipelineOptions(num_threads=cfg.num_threads, random_seed=cfg.seed,
                                               min_model_size=cfg.min_model_size)
    opts.mapper.init_min_num_inliers = int(cfg.init_min_num_inliers)
    if fixed_intrinsics:  # the charts' K and the rig rotations are exact
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
        opts.ba_refine_sensor_from_rig = False
    return opts


def _run_charts(panoramas: list[Panorama], cfg: ColmapConfig, work: Path) -> tuple[dict, list[RegisteredImage], int]:
    """CHARTS mode: returns (reconstructions, registered images of the largest one, image count)."""
    pycolmap = _pycolmap()
    chart_cfg = _chart_config(panoramas, cfg)
    image_dir, db, sparse = work / "images", work / "database.db", work / "sparse"
    sparse.mkdir(parents=True, exist_ok=True)
    num_images = _write_charts(panoramas, chart_cfg, image_dir)
    _extract_and_match(db, image_dir, chart_cfg, cfg)
    recs = pycolmap.incremental_mapping(db, image_dir, sparse, _mapping_options(cfg, fixed_intrinsics=True))
    chart_from_pano = np.transpose(chart_rotations(chart_cfg), (0, 2, 1))
    regs = []
    for name, cam_from_world in _registered_images(recs):
        prefix, pano_file = name.split("/", 1)
        chart_index = int(prefix[len("chart"):])
        regs.append(RegisteredImage(_pano_index(pano_file), cam_from_world, chart_from_pano[chart_index]))
    return recs, regs, num_images


# ------------------------------------------------------- PANORAMA / SPHERICAL

def _run_pycolmap_panorama(panoramas: list[Panorama], cfg: ColmapConfig, work: Path,
                           mode: ColmapMode) -> tuple[dict, list[RegisteredImage], int]:
    """PANORAMA / SPHERICAL via pycolmap.panorama.reconstruct (its own rendering and rig)."""
    _pycolmap()
    from pycolmap import panorama as pp

    pano_dir = work / "panoramas"
    for i, pano in enumerate(panoramas):
        _write_png(pano_dir / _pano_name(i), pano.image)
    spherical = mode is ColmapMode.SPHERICAL
    render = pp.PanoRenderType.SPHERICAL if spherical else pp.PanoRenderType.PERSPECTIVE_OVERLAPPING
    opts = pp.PanoramaReconstructionOptions(matcher=pp.Matcher.EXHAUSTIVE, mapper=pp.Mapper.INCREMENTAL,
                                            render_type=render, random_seed=cfg.seed, num_threads=cfg.num_threads,
                                            use_gpu=False, show_progress=False)
    recs = pp.reconstruct(pano_dir, work / "out", opts)
    if spherical:
        cams_from_pano = [np.eye(3)]
    else:
        ro = pp.PANO_RENDER_OPTIONS[render]
        cams_from_pano = [np.asarray(r) for r in pp.get_virtual_rotations(ro.num_steps_yaw, ro.pitches_deg)]
    regs = []
    for name, cam_from_world in _registered_images(recs):
        cam_index = 0
        if not spherical:  # "pano_camera{idx}/pano_III.png"
            prefix, name = name.split("/", 1)
            cam_index = int(prefix[len("pano_camera"):])
        regs.append(RegisteredImage(_pano_index(name), cam_from_world, cams_from_pano[cam_index]))
    num_images = len(panoramas) * len(cams_from_pano)
    return recs, regs, num_images


# ------------------------------------------------------------ pose recovery

def _pano_index(file_name: str) -> int:
    """``pano_III.png`` -> III."""
    return int(Path(file_name).stem.split("_")[-1])


def _largest(recs: dict[Any, Any]) -> Any:
    return max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None


def _registered_images(recs: dict) -> list[tuple[str, np.ndarray]]:
    """(image name, cam_from_world (4, 4)) of every posed image of the largest reconstruction."""
    rec = _largest(recs)
    if rec is None:
        return []
    return [(im.name, _pose_from_rigid(im.cam_from_world())) for im in rec.images.values() if im.has_pose]


def pano_poses_from_images(regs: list[RegisteredImage], num_panos: int,
                           min_images: int = 1) -> list[np.ndarray | None]:
    """world_from_pano (4, 4) per panorama from its registered images, None below ``min_images``.

    ``world_from_pano = inv(cam_from_world) @ [cam_from_pano | 0]``: centre = mean image centre,
    rotation = chordal mean of ``R_world_from_cam @ R_cam_from_pano``.
    """
    out: list[np.ndarray | None] = [None] * num_panos
    for p in range(num_panos):
        mine = [r for r in regs if r.pano_index == p]
        if len(mine) < min_images:
            continue
        world_from_cams = [invert_pose(r.cam_from_world) for r in mine]
        rots = np.stack([w[:3, :3] @ r.cam_from_pano for w, r in zip(world_from_cams, mine)])
        centre = np.mean([w[:3, 3] for w in world_from_cams], axis=0)
        out[p] = make_pose(average_rotations(rots), centre)
    return out


# -------------------------------------------------------------------- API

def run_colmap_baseline(panoramas: list[Panorama], mode: ColmapMode = ColmapMode.CHARTS,
                        workdir: Path | None = None, cfg: ColmapConfig | None = None) -> ColmapResult:
    """Run COLMAP on ``panoramas`` and return per-panorama world_from_cam (ERP optical frame) or None.

    ``workdir``: where images, database and models go (kept); None = a temporary folder, removed.
    A COLMAP failure (no initial pair, nothing registered) is a result with ``error`` set, not an
    exception; bad inputs raise :class:`InputError`.
    """
    if not isinstance(mode, ColmapMode):
        raise InputError("mode", f"expected a ColmapMode, got {mode!r}")
    cfg = cfg or ColmapConfig()
    _check_panoramas(panoramas)
    pycolmap = _pycolmap()
    t0 = time.perf_counter()
    tmp = None
    if workdir is None:
        tmp = tempfile.mkdtemp(prefix="colmap_baseline_")
        work = Path(tmp)
    else:
        work = Path(workdir)
        work.mkdir(parents=True, exist_ok=True)
    try:
        with _quiet_logging(cfg.quiet):
            pycolmap.set_random_seed(cfg.seed)
            if mode is ColmapMode.CHARTS:
                recs, regs, num_images = _run_charts(panoramas, cfg, work)
            else:
                recs, regs, num_images = _run_pycolmap_panorama(panoramas, cfg, work, mode)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    poses = pano_poses_from_images(regs, len(panoramas), cfg.min_registered_images)
    return _result(mode, recs, regs, poses, num_images, time.perf_counter() - t0)


def _result(mode: ColmapMode, recs: dict, regs: list[RegisteredImage], poses: list[np.ndarray | None],
            num_images: int, time_s: float) -> ColmapResult:
    rec = _largest(recs)
    n_reg = sum(p is not None for p in poses)
    error = None
    if rec is None:
        error = "COLMAP created no reconstruction (no initial pair with enough inliers / triangulation angle)"
    elif n_reg < 2:
        error = f"only {n_reg} panorama registered: no relative pose"
    notes = []
    if len(recs) > 1:
        sizes = sorted((r.num_reg_images() for r in recs.values()), reverse=True)
        notes.append(f"{len(recs)} disconnected models (registered images {sizes}); the largest is used")
    return ColmapResult(mode=mode, registered_fraction=n_reg / len(poses), world_from_cam=poses,
                        num_points3d=int(rec.num_points3D()) if rec is not None else 0, time_s=float(time_s),
                        num_models=len(recs), num_registered_images=len(regs), num_images=num_images,
                        error=error, notes=notes)


def result_ate(result: ColmapResult, panoramas: list[Panorama], with_scale: bool = True) -> AteResult | None:
    """ATE (Sim(3) aligned) over the registered panoramas with ground truth; None if fewer than 3.

    Two centres cannot fix a similarity (metrics.ate would fall back to a rotation-only alignment
    with scale 1, meaningless in COLMAP's arbitrary scale).
    """
    if len(panoramas) != len(result.world_from_cam):
        raise InputError("panoramas", f"expected {len(result.world_from_cam)} panoramas, got {len(panoramas)}")
    pairs = [(e, p.world_from_cam_gt) for e, p in zip(result.world_from_cam, panoramas)
             if e is not None and p.world_from_cam_gt is not None]
    if len(pairs) < 3:
        return None
    return ate([e for e, _ in pairs], [g for _, g in pairs], with_scale=with_scale)
