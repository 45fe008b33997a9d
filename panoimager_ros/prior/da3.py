"""Depth Anything 3 prior: one multi-view forward pass over all charts of all panoramas.

The network is built from the package's own config yaml (``depth_anything_3/configs/<name>.yaml``)
through ``depth_anything_3.cfg.create_object``, never through ``depth_anything_3.api``
(which imports torchvision and the Hugging Face hub mixin). Weights come from a local
checkpoint directory in the layout of the published checkpoints:

* ``config.json`` — ``{"model_name": "da3-small", ...}`` (the mixin's init kwargs);
* ``model.safetensors`` — the state dict of the API wrapper, keys prefixed ``model.``
  (an unprefixed network state dict is accepted too).

Nothing is ever downloaded (``HF_HUB_OFFLINE=1`` is set defensively).

DA3 outputs, for ``B = 1`` batch of ``S`` views at the network resolution:

* ``depth`` [1, S, h, w] z-depth (exp activation, > 0), model units;
* ``depth_conf`` [1, S, h, w] ``1 + exp(logit)`` ("expp1"), mapped to ``[0, 1]``
  as ``1 - 1 / conf = sigmoid(logit)``;
* ``extrinsics`` [1, S, 3, 4] **world-to-camera** (OpenCV optical, the camera head decodes
  camera-to-world and inverts it), i.e. our ``cam_from_world``, in the frame of DA3's reference view;
* ``intrinsics`` [1, S, 3, 3] predicted K (unused: the charts' K is known; the ratio of
  predicted to known focal length is reported in the diagnostics).

Any-view models (da3-small/base/large/giant) give up-to-scale geometry; the result fixes the
first panorama baseline to 1 (:class:`ScaleKind.UP_TO_SCALE`). The nested model
(``da3nested-giant-large``) is metric (:class:`ScaleKind.METRIC`). Mono-only models
(da3metric-large, da3mono-large) have no camera head and are refused.
"""

from __future__ import annotations

import enum
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import BackendUnavailableError, ConfigError, InputError
from panoimager_ros.core.types import Chart, Panorama, PriorResult, ScaleKind
from panoimager_ros.prior.rig import assemble_learned_result, check_pano_count

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
_PATCH = 14  # DA3 ViT patch size: network input sides must be multiples of it
_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)
_POSE_MODELS = ("da3-small", "da3-base", "da3-large", "da3-giant", "da3nested-giant-large")


class Da3RefView(enum.Enum):
    """DA3's choice of the reference view that anchors its world frame (the result re-anchors anyway)."""

    FIRST = "first"
    MIDDLE = "middle"
    SADDLE_BALANCED = "saddle_balanced"
    SADDLE_SIM_RANGE = "saddle_sim_range"


@dataclass
class Da3Config:
    """Depth Anything 3 backend options."""

    checkpoint_dir: str | None = None  # local dir with config.json + model.safetensors; None = unavailable
    model_name: str = "da3-small"  # config preset, used when config.json names none
    input_size: int = 504  # network input side (px), rounded to a multiple of 14; charts are resized to it
    device: str = "cpu"  # torch device, e.g. "cpu", "cuda", "cuda:1"
    autocast: bool = True  # bf16/fp16 autocast of the backbone on CUDA (ignored on CPU)
    ref_view: Da3RefView = Da3RefView.SADDLE_BALANCED  # DA3 reference-view strategy
    max_views: int = 400  # refuse more charts than this in one forward pass (memory guard)

    def __post_init__(self) -> None:
        if self.model_name not in _POSE_MODELS:
            raise ConfigError("prior.da3.model_name", f"expected one of {_POSE_MODELS} (models with a camera "
                                                      f"head), got {self.model_name!r}")
        if int(self.input_size) < _PATCH:
            raise ConfigError("prior.da3.input_size", f"must be >= {_PATCH}, got {self.input_size}")
        if not isinstance(self.ref_view, Da3RefView):
            raise ConfigError("prior.da3.ref_view", f"expected a Da3RefView, got {self.ref_view!r}")
        if int(self.max_views) < 1:
            raise ConfigError("prior.da3.max_views", f"must be >= 1, got {self.max_views}")


def network_side(input_size: int) -> int:
    """Network input side: ``input_size`` rounded to the nearest multiple of 14 (at least 14)."""
    return max(_PATCH, int(round(input_size / _PATCH)) * _PATCH)


# ------------------------------------------------------------------ loading

def _import_da3() -> tuple[Any, Any]:
    """(create_object, load_config) of depth_anything_3, without its api module."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("DA3_LOG_LEVEL", "WARN")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from depth_anything_3.cfg import create_object, load_config
    except ImportError as exc:
        raise BackendUnavailableError("da3", f"package depth_anything_3 not importable ({exc})") from exc
    return create_object, load_config


def build_da3_network(model_name: str) -> Any:
    """DepthAnything3Net of a preset, RANDOM weights, eval mode (offline; no torchvision)."""
    if model_name not in _POSE_MODELS:
        raise ConfigError("prior.da3.model_name", f"expected one of {_POSE_MODELS}, got {model_name!r}")
    create_object, load_config = _import_da3()
    yaml_path = Path(_package_dir()) / "configs" / f"{model_name}.yaml"
    if not yaml_path.is_file():
        raise BackendUnavailableError("da3", f"config preset {yaml_path} is missing from the installed package")
    return create_object(load_config(str(yaml_path))).eval()


def _package_dir() -> str:
    """Directory of the installed depth_anything_3 package (it may be a namespace package)."""
    import depth_anything_3.cfg as da3_cfg

    return str(Path(da3_cfg.__file__).resolve().parent)


def check_checkpoint_dir(checkpoint_dir: str | None) -> tuple[Path, Path]:
    """(model dir, config file) of a Depth Anything 3 checkpoint, or BackendUnavailableError."""
    if checkpoint_dir is None:
        raise BackendUnavailableError("da3", "no checkpoint configured (prior.da3.checkpoint_dir); "
                                             "weights are never downloaded")
    d = Path(checkpoint_dir)
    if not d.is_dir():
        raise BackendUnavailableError("da3", f"checkpoint directory {d} does not exist")
    for name in (CONFIG_NAME, WEIGHTS_NAME):
        if not (d / name).is_file():
            raise BackendUnavailableError("da3", f"checkpoint directory {d} has no {name} "
                                                 f"(expected {CONFIG_NAME} + {WEIGHTS_NAME})")
    return d / CONFIG_NAME, d / WEIGHTS_NAME


def _model_name_from(config_path: Path, default: str) -> str:
    try:
        meta = json.loads(config_path.read_text())
    except (OSError, ValueError) as exc:
        raise BackendUnavailableError("da3", f"{config_path} is not valid JSON ({exc})") from exc
    name = meta.get("model_name", default) if isinstance(meta, dict) else default
    if name not in _POSE_MODELS:
        raise BackendUnavailableError("da3", f"{config_path} names model {name!r}; supported: {_POSE_MODELS}")
    return str(name)


def load_da3_network(config: Da3Config) -> tuple[Any, str]:
    """Build the network named by the checkpoint and load its weights: ``(net on config.device, model_name)``."""
    config_path, weights_path = check_checkpoint_dir(config.checkpoint_dir)
    model_name = _model_name_from(config_path, config.model_name)
    net = build_da3_network(model_name)
    from safetensors.torch import load_file

    state = load_file(str(weights_path))
    if state and all(k.startswith("model.") for k in state):
        state = {k[len("model."):]: v for k, v in state.items()}
    result = net.load_state_dict(state, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise BackendUnavailableError(
            "da3", f"{weights_path} does not match {model_name}: {len(result.missing_keys)} missing keys "
                   f"(e.g. {result.missing_keys[:2]}), {len(result.unexpected_keys)} unexpected "
                   f"(e.g. {result.unexpected_keys[:2]}); is prior.da3.model_name / config.json right?")
    return net.to(config.device), model_name


def save_da3_checkpoint(net: Any, model_name: str, directory: str) -> Path:
    """Write ``net`` as a checkpoint directory (config.json + model.safetensors, keys prefixed ``model.``)."""
    from safetensors.torch import save_file

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    (d / CONFIG_NAME).write_text(json.dumps({"model_name": model_name}))
    state = {f"model.{k}": v.detach().cpu().contiguous().clone() for k, v in net.state_dict().items()}
    save_file(state, str(d / WEIGHTS_NAME))
    return d


# -------------------------------------------------------------- inference

def charts_to_tensor(charts: list[Chart], side: int, device: str) -> Any:
    """uint8 RGB charts -> ImageNet-normalised float tensor [1, S, 3, side, side]."""
    import torch
    import torch.nn.functional as F

    shape = charts[0].image.shape
    for c in charts:
        if c.image.shape != shape or c.image.ndim != 3 or c.image.shape[2] != 3:
            raise InputError(f"chart {c.pano_index}/{c.chart_index}", f"expected RGB of shape {shape}, "
                                                                       f"got {c.image.shape}")
    x = torch.from_numpy(np.stack([c.image for c in charts])).to(device).permute(0, 3, 1, 2).float() / 255.0
    if x.shape[-2:] != (side, side):
        x = F.interpolate(x, size=(side, side), mode="bilinear", align_corners=False, antialias=True)
    mean = torch.tensor(_IMAGENET_MEAN, device=device).view(1, 3, 1, 1)
    std = torch.tensor(_IMAGENET_STD, device=device).view(1, 3, 1, 1)
    return ((x - mean) / std)[None]


def expp1_to_unit(conf: np.ndarray) -> np.ndarray:
    """DA3/VGGT confidence ``1 + exp(logit)`` -> ``sigmoid(logit) = 1 - 1 / conf`` in [0, 1]."""
    c = np.asarray(conf, dtype=np.float64)
    return np.clip(1.0 - 1.0 / np.maximum(c, 1.0), 0.0, 1.0).astype(np.float32)


def resize_maps(maps: Any, h: int, w: int) -> np.ndarray:
    """Tensor [S, h', w'] -> numpy float32 (S, h, w), bilinear (align_corners False)."""
    import torch.nn.functional as F

    m = maps.float()
    if tuple(m.shape[-2:]) != (h, w):
        m = F.interpolate(m[:, None], size=(h, w), mode="bilinear", align_corners=False)[:, 0]
    return m.detach().cpu().numpy().astype(np.float32)


def as_cam_from_world(extrinsics: np.ndarray) -> list[np.ndarray]:
    """DA3 / VGGT extrinsics (S, 3, 4) or (S, 4, 4), world-to-camera OpenCV -> list of (4, 4) cam_from_world."""
    e = np.asarray(extrinsics, dtype=np.float64)
    if e.ndim != 3 or e.shape[1:] not in ((3, 4), (4, 4)):
        raise InputError("extrinsics", f"expected (S, 3, 4) or (S, 4, 4), got {e.shape}")
    out = []
    for m in e:
        p = np.eye(4)
        p[:3, :] = m[:3, :]
        out.append(p)
    return out


class Da3Prior:
    """Geometry prior from Depth Anything 3 (any-view camera + depth heads), snapped to the chart rigs."""

    name = "da3"

    def __init__(self, config: Da3Config | None = None, network: Any = None, model_name: str | None = None) -> None:
        """``network``: an already-built DepthAnything3Net (tests); otherwise loaded lazily from the checkpoint."""
        self.config = config or Da3Config()
        self._net = network
        self._model_name = model_name or self.config.model_name

    def _network(self) -> Any:
        if self._net is None:
            self._net, self._model_name = load_da3_network(self.config)
        return self._net

    def predict(self, charts: list[Chart]) -> dict[str, np.ndarray]:
        """Raw DA3 outputs at chart resolution: depth, conf (S, h, w), extrinsics (S, 3|4, 4), intrinsics (S, 3, 3)."""
        import torch

        if not charts:
            raise InputError("charts", "expected at least one chart")
        if len(charts) > self.config.max_views:
            raise ConfigError("prior.da3.max_views", f"{len(charts)} charts exceed the limit {self.config.max_views}; "
                                                     "use fewer panoramas or raise the limit")
        net = self._network()
        side = network_side(self.config.input_size)
        device = next(net.parameters()).device
        x = charts_to_tensor(charts, side, str(device))
        use_amp = self.config.autocast and device.type == "cuda"
        dtype = torch.bfloat16 if use_amp and torch.cuda.is_bf16_supported() else torch.float16
        with torch.inference_mode(), torch.autocast(device_type=device.type, dtype=dtype, enabled=use_amp):
            out = net(x, None, None, [], False, False, self.config.ref_view.value)
        if out.get("extrinsics") is None:
            raise BackendUnavailableError("da3", f"model {self._model_name} returned no extrinsics (no camera head)")
        h, w = charts[0].image.shape[:2]
        return {
            "depth": resize_maps(out["depth"][0], h, w),
            "conf": resize_maps(out["depth_conf"][0], h, w) if out.get("depth_conf") is not None
            else np.ones((len(charts), h, w), np.float32),
            "extrinsics": out["extrinsics"][0].float().cpu().numpy(),
            "intrinsics": out["intrinsics"][0].float().cpu().numpy(),
            "net_side": np.array(side),
            "is_metric": np.array(int(getattr(out, "is_metric", 0) or 0)),
        }

    def estimate(self, panoramas: list[Panorama], charts: list[Chart]) -> PriorResult:
        """Poses and depth of the panoramas from one multi-view forward pass, snapped to the rig."""
        check_pano_count(panoramas, charts)
        pred = self.predict(charts)
        metric = bool(pred["is_metric"]) or self._model_name.startswith("da3nested")
        depth = np.where(np.isfinite(pred["depth"]) & (pred["depth"] > 0), pred["depth"], 0.0)
        result = assemble_learned_result(
            charts,
            as_cam_from_world(pred["extrinsics"]),
            list(depth),
            list(expp1_to_unit(pred["conf"])),
            ScaleKind.METRIC if metric else ScaleKind.UP_TO_SCALE,
            self.name,
        )
        side = float(pred["net_side"])
        known = np.array([c.K[0, 0] * side / c.image.shape[1] for c in charts])
        result.diagnostics.extra["focal_ratio_pred_over_known"] = (pred["intrinsics"][:, 0, 0] / known).tolist()
        result.diagnostics.extra["model_name"] = self._model_name
        return result
