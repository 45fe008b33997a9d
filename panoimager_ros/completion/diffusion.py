"""MVGenMaster-style geometry-conditioned latent diffusion backend (optional, lazy ``diffusers``).

The denoiser predicts noise on the target latent from input channels concatenated
at latent resolution (``C`` = VAE latent channels, ``f`` = VAE downsampling):

====================  ========  ==================================================
channels              count     content
====================  ========  ==================================================
noisy target latent   C         x_t^(n)
reference latent      C         VAE(I_r), I_r = reference pano rendered at the target rotation
warped RGB latent     C         VAE(I^warp_{r->t}) (gated: mean RGB)
warped disparity      1         median(D) / D^warp, 0 = unknown (gated: 0)
mask                  1         M_{r->t}, area-downsampled
Plücker rays          6         target rays in the reference frame (d, o x d), o / median depth
                                (gated: identity relative pose, i.e. o = 0, target-frame rays)
====================  ========  ==================================================

so ``unet.config.in_channels == 3 C + 8`` and ``out_channels == C``.

Checkpoint layout (``DiffusionConfig.checkpoint_dir``), diffusers format, loaded
with ``from_pretrained(..., local_files_only=True)`` and ``HF_HUB_OFFLINE=1``:

* ``unet/config.json`` + ``unet/diffusion_pytorch_model.safetensors`` (``UNet2DModel``,
  or ``UNet2DConditionModel``, which then gets a zero context token);
* ``vae/config.json`` + ``vae/diffusion_pytorch_model.safetensors`` (``AutoencoderKL``);
* ``scheduler/scheduler_config.json`` (DDIM is used, built from that config).

A missing file raises :class:`BackendUnavailableError` naming it. Classifier-free
guidance (``guidance_scale != 1``) contrasts the conditions with their fallbacks.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.completion.conditions import TargetConditions
from panoimager_ros.completion.config import CompletionConfig
from panoimager_ros.core.errors import BackendUnavailableError, InputError
from panoimager_ros.geometry.pinhole import pixel_rays
from panoimager_ros.geometry.se3 import invert_pose

WEIGHT_NAMES = ("diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.bin")
EXTRA_CHANNELS = 8  # disparity (1) + mask (1) + Plücker (6)


def _check_layout(root: Path) -> None:
    for sub, cfg_name in (("unet", "config.json"), ("vae", "config.json"), ("scheduler", "scheduler_config.json")):
        if not (root / sub / cfg_name).is_file():
            raise BackendUnavailableError("diffusion", f"missing file {root / sub / cfg_name}")
        if sub != "scheduler" and not any((root / sub / w).is_file() for w in WEIGHT_NAMES):
            raise BackendUnavailableError("diffusion", f"missing file {root / sub / WEIGHT_NAMES[0]}")


def _import_diffusers() -> Any:
    os.environ["HF_HUB_OFFLINE"] = "1"
    try:
        import diffusers
        import torch
    except ImportError as exc:
        raise BackendUnavailableError("diffusion",
                                      f"python package missing: {exc.name} (pip install diffusers)") from exc
    return diffusers, torch


def plucker_rays(
    K: np.ndarray, cam_from_world_t: np.ndarray, cam_from_world_r: np.ndarray | None, hw: tuple[int, int], scale: float
) -> np.ndarray:
    """(6, h, w) Plücker coordinates (d, o x d) of the target rays in the reference frame.

    ``cam_from_world_r=None`` is the identity-pose fallback (rays in the target frame, o = 0).
    ``scale`` divides the ray origin (scene units -> normalised).
    """
    d = pixel_rays(np.asarray(K, np.float64), *hw)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    if cam_from_world_r is None:
        o = np.zeros(3)
    else:
        r_from_t = np.asarray(cam_from_world_r, np.float64) @ invert_pose(np.asarray(cam_from_world_t, np.float64))
        d = d @ r_from_t[:3, :3].T
        o = r_from_t[:3, 3] / max(scale, 1e-9)
    m = np.cross(np.broadcast_to(o, d.shape), d)
    return np.concatenate([d, m], axis=-1).transpose(2, 0, 1).astype(np.float32)


class DiffusionBackend:
    """Latent diffusion completion from a local checkpoint (see the module docstring)."""

    name = "diffusion"

    def __init__(self, cfg: CompletionConfig | None = None, components: dict[str, Any] | None = None) -> None:
        """Load from ``cfg.diffusion.checkpoint_dir``, or take ready ``components`` (unet, vae, scheduler)."""
        self.cfg = cfg or CompletionConfig()
        dcfg = self.cfg.diffusion
        diffusers, torch = _import_diffusers()
        self._torch = torch
        self.device = torch.device(dcfg.device)
        self.dtype = torch.float16 if dcfg.half_precision and self.device.type == "cuda" else torch.float32
        if components is None:
            components = self._load(diffusers, dcfg.checkpoint_dir)
        self.unet = components["unet"].to(self.device, self.dtype).eval()
        self.vae = components["vae"].to(self.device, self.dtype).eval()
        self.scheduler = diffusers.DDIMScheduler.from_config(components["scheduler"].config)
        self.latent_channels = int(self.vae.config.latent_channels)
        self.vae_factor = 2 ** (len(self.vae.config.block_out_channels) - 1)
        self.scaling = float(getattr(self.vae.config, "scaling_factor", 0.18215))
        expected = 3 * self.latent_channels + EXTRA_CHANNELS
        if int(self.unet.config.in_channels) != expected or int(self.unet.config.out_channels) != self.latent_channels:
            raise BackendUnavailableError(
                "diffusion", f"unet expects in/out channels {expected}/{self.latent_channels} for this VAE, "
                f"checkpoint has {self.unet.config.in_channels}/{self.unet.config.out_channels}")

    @staticmethod
    def _load(diffusers: Any, checkpoint_dir: str | None) -> dict[str, Any]:
        if checkpoint_dir is None:
            raise BackendUnavailableError("diffusion", "completion.diffusion.checkpoint_dir is not set")
        root = Path(checkpoint_dir)
        _check_layout(root)
        cls_name = json.loads((root / "unet" / "config.json").read_text()).get("_class_name", "UNet2DModel")
        unet_cls = getattr(diffusers, cls_name, None)
        if unet_cls is None or cls_name not in ("UNet2DModel", "UNet2DConditionModel"):
            raise BackendUnavailableError(
                "diffusion", f"unet/_class_name {cls_name!r}: expected UNet2DModel or UNet2DConditionModel")
        return {
            "unet": unet_cls.from_pretrained(root / "unet", local_files_only=True),
            "vae": diffusers.AutoencoderKL.from_pretrained(root / "vae", local_files_only=True),
            "scheduler": diffusers.DDIMScheduler.from_pretrained(root / "scheduler", local_files_only=True),
        }

    # ------------------------------------------------------------ conditioning

    def _encode(self, rgb01: np.ndarray) -> Any:  # rgb01 (h, w, 3) in [0, 1] -> [1, C, h/f, w/f]
        t = self._torch.from_numpy(np.ascontiguousarray(rgb01.transpose(2, 0, 1))).to(self.device, self.dtype)
        return self.vae.encode(t[None] * 2.0 - 1.0).latent_dist.mode() * self.scaling

    def _small(self, arr: np.ndarray) -> Any:  # (k, h, w) -> [1, k, h/f, w/f], area mean
        t = self._torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32)).to(self.device, self.dtype)
        return self._torch.nn.functional.avg_pool2d(t[None], self.vae_factor)

    def conditioning(self, c: TargetConditions, use_conditions: bool = True) -> Any:
        """[1, 2 C + 8, h/f, w/f] condition channels (everything but the noisy latent).

        ``use_conditions=False`` gives the all-fallback (unconditional) tensor used for guidance.
        """
        t = c.target
        hw = (t.height, t.width)
        if hw[0] % self.vae_factor or hw[1] % self.vae_factor:
            raise InputError(f"target {c.index}",
                             f"expected a size divisible by the VAE factor {self.vae_factor}, got {hw}")
        ref = c.reference_rgb if c.reference_rgb is not None else c.warp_rgb
        gate_rgb, gate_depth, gate_pose = (c.gate.rgb, c.gate.depth, c.gate.pose) if use_conditions else (False,) * 3
        warp = c.warp_rgb if gate_rgb else np.broadcast_to(c.fallback_rgb, c.warp_rgb.shape).astype(np.float32)
        depth = c.warp_depth if gate_depth else np.zeros_like(c.warp_depth)
        scale = float(np.median(c.warp_depth[c.warp_depth > 0])) if (c.warp_depth > 0).any() else 1.0
        disp = np.where(depth > 0, scale / np.maximum(depth, 1e-9), 0.0)
        mask = c.mask.astype(np.float32) if use_conditions else np.zeros(hw, np.float32)
        ref_pose = c.reference_cam_from_world if gate_pose else None
        pl = plucker_rays(t.K, t.cam_from_world, ref_pose, hw, scale)
        torch = self._torch
        parts = [self._encode(ref), self._encode(warp), self._small(np.stack([disp, mask])), self._small(pl)]
        return torch.cat(parts, 1)

    # ------------------------------------------------------------ sampling

    def _eps(self, latents: Any, t: Any, cond: Any) -> Any:
        inp = self._torch.cat([self.scheduler.scale_model_input(latents, t), cond], dim=1)
        if type(self.unet).__name__ == "UNet2DConditionModel":
            ctx = self._torch.zeros(latents.shape[0], 1, int(self.unet.config.cross_attention_dim),
                                    device=self.device, dtype=self.dtype)
            return self.unet(inp, t, encoder_hidden_states=ctx).sample
        return self.unet(inp, t).sample

    def complete(self, conditions: TargetConditions) -> tuple[np.ndarray, np.ndarray]:
        """Return (rgb (h, w, 3) uint8, pixel_reliability (h, w) float32)."""
        torch, dcfg, c = self._torch, self.cfg.diffusion, conditions
        with torch.no_grad():
            cond = self.conditioning(c, True)
            guide = abs(dcfg.guidance_scale - 1.0) > 1e-6
            uncond = self.conditioning(c, False) if guide else None
            gen = torch.Generator(device="cpu").manual_seed(int(dcfg.seed) + int(c.index))
            shape = (1, self.latent_channels, cond.shape[2], cond.shape[3])
            latents = torch.randn(shape, generator=gen).to(self.device, self.dtype) * self.scheduler.init_noise_sigma
            self.scheduler.set_timesteps(int(dcfg.steps))
            for t in self.scheduler.timesteps:
                eps = self._eps(latents, t, cond)
                if uncond is not None:
                    eps_u = self._eps(latents, t, uncond)
                    eps = eps_u + dcfg.guidance_scale * (eps - eps_u)
                latents = self.scheduler.step(eps, t, latents).prev_sample
            img = self.vae.decode(latents / self.scaling).sample[0]
        rgb = ((img.float().clamp(-1, 1) + 1.0) * 127.5).round().byte().permute(1, 2, 0).cpu().numpy()
        rel = np.where(c.mask, c.pixel_reliability, self.cfg.filled_reliability).astype(np.float32)
        return rgb, rel
