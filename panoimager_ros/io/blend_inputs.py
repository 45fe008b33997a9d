"""The captured photos of a refinement output, for novel views blended from them (``panoimager render``).

``refine`` writes ``OUT/inputs/input_NNN.png`` (the panoramas as the pipeline processed them, in
``poses.tum`` order) when ``output.photo_blend.enabled``; :func:`photo_renderer` reads them back
with their poses, the blend parameters of ``report.json``'s config (the defaults where absent)
and the Gaussians, and returns what ``panoimager render --blend photos`` draws.
"""

from __future__ import annotations

import enum
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.io.atomic import atomic_write_png

INPUTS = "inputs"  # the output folder's subfolder of photos


class Blend(enum.Enum):
    """What ``panoimager render`` draws."""

    AUTO = "auto"  # the photos blend when the output holds them, else the Gaussians
    GAUSSIAN = "gaussian"  # the Gaussians alone
    PHOTOS = "photos"  # the photos blended by the map's depth (splat/photo_blend.py)


RenderFn = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]  # (world_from_cam, h) -> (rgb, ray depth)


def input_path(folder: Path, i: int) -> Path:
    """``folder/inputs/input_NNN.png``."""
    return folder / INPUTS / f"input_{i:03d}.png"


def write_inputs(folder: Path, images: Sequence[np.ndarray]) -> None:
    """Each (H, 2H, 3) uint8 RGB panorama as ``inputs/input_NNN.png``."""
    for i, image in enumerate(images):
        atomic_write_png(input_path(folder, i), image)


def read_inputs(folder: Path, count: int) -> list[np.ndarray] | None:
    """The ``count`` photos of ``folder/inputs`` as (H, 2H, 3) uint8 RGB, or None when the folder has none."""
    import cv2

    if not (folder / INPUTS).is_dir():
        return None
    out = []
    for i in range(count):
        path = input_path(folder, i)
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        if bgr is None or bgr.shape[1] != 2 * bgr.shape[0]:
            raise InputError(str(path), f"expected a readable 2:1 PNG, one per pose of poses.tum ({count})")
        out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return out


def _saved(folder: Path, section: str, key: str, fields: Any) -> Any:
    """The dataclass ``fields`` built from ``folder/report.json``'s ``config[section][key]`` (its defaults for the
    keys the report lacks, or for all of them without a report).
    """
    report = folder / "report.json"
    try:
        saved = json.loads(report.read_text())["config"].get(section, {}).get(key, {}) if report.is_file() else {}
        return fields(**{k: v for k, v in saved.items() if k in fields.__dataclass_fields__})
    except ConfigError as exc:  # a ValueError too: caught first
        raise InputError(str(report), f"expected valid {section}.{key} settings ({exc})") from exc
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(str(report), f"expected a panoimager report.json with a config ({exc})") from exc


def blend_config(folder: Path) -> Any:
    """The PhotoBlendConfig of ``folder/report.json``'s config (defaults for the keys it lacks)."""
    from panoimager_ros.splat.blend_config import PhotoBlendConfig

    return _saved(folder, "output", "photo_blend", PhotoBlendConfig)


def capture_mask(folder: Path, height: int) -> np.ndarray | None:
    """(height, 2 height) bool, True = the captures' directions the fit ignored (``folder/report.json``'s
    ``prior.mask``: a tripod, a robot body); None when nothing was masked.
    """
    from panoimager_ros.prior.mask import MaskConfig, ignore_mask

    return ignore_mask(_saved(folder, "prior", "mask", MaskConfig), height, 2 * height)


def photo_renderer(folder: Path, model: Any, blend: Blend) -> tuple[RenderFn, str]:
    """(what ``render`` draws at a pose, a one-line note of which) for the refine output ``folder``."""
    from panoimager_ros.io.tum import read_tum
    from panoimager_ros.splat.photo_blend import gaussian_draw, model_blender

    draw = gaussian_draw(model)
    if blend is Blend.GAUSSIAN:
        return draw, "the Gaussians"
    photos = None
    if (folder / INPUTS).is_dir():  # poses.tum is read only when there are photos to place
        _stamps, poses = read_tum(folder / "poses.tum")
        photos = read_inputs(folder, len(poses))
    if photos is None:
        if blend is Blend.PHOTOS:
            raise InputError(f"{folder}/{INPUTS}", "expected the photos of the refinement (written when "
                                                  "output.photo_blend.enabled); use --blend gaussian without them")
        return draw, "the Gaussians (no inputs/ to blend)"
    blender = model_blender(model, list(zip(photos, poses)), blend_config(folder),
                            capture_mask(folder, photos[0].shape[0]))

    def render(world_from_cam: np.ndarray, height: int) -> tuple[np.ndarray, np.ndarray]:
        out = blender.render(world_from_cam, height)
        assert out.depth is not None  # PhotoBlendRenderer.render sets it
        return out.image.astype(np.float32), out.depth

    return render, f"{len(photos)} photos blended by the map's depth"
