import numpy as np
import pytest

pytest.importorskip("diffusers")
torch = pytest.importorskip("torch")

from panoimager_ros.completion.conditions import GateSample, TargetConditions  # noqa: E402
from panoimager_ros.completion.config import CompletionConfig, DiffusionConfig  # noqa: E402
from panoimager_ros.completion.diffusion import EXTRA_CHANNELS, DiffusionBackend, plucker_rays  # noqa: E402
from panoimager_ros.completion.targets import TargetCamera  # noqa: E402
from panoimager_ros.core.errors import BackendUnavailableError  # noqa: E402
from panoimager_ros.geometry.pinhole import intrinsics_from_fov  # noqa: E402
from panoimager_ros.geometry.se3 import make_pose  # noqa: E402

SIZE = 16
LATENT = 4


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from diffusers import AutoencoderKL, DDIMScheduler, UNet2DModel

    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("ckpt")
    UNet2DModel(sample_size=SIZE // 2, in_channels=3 * LATENT + EXTRA_CHANNELS, out_channels=LATENT,
                block_out_channels=(8, 16), layers_per_block=1, norm_num_groups=4,
                down_block_types=("DownBlock2D", "DownBlock2D"),
                up_block_types=("UpBlock2D", "UpBlock2D")).save_pretrained(root / "unet")
    AutoencoderKL(in_channels=3, out_channels=3, latent_channels=LATENT, block_out_channels=(8, 8),
                  down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2,
                  layers_per_block=1, norm_num_groups=4, sample_size=SIZE).save_pretrained(root / "vae")
    DDIMScheduler(num_train_timesteps=100).save_pretrained(root / "scheduler")
    return root


def _conditions(gate: GateSample | None = None):
    gate = GateSample() if gate is None else gate
    K = intrinsics_from_fov(90.0, SIZE, SIZE)
    cam = make_pose(np.eye(3), [0.0, 0.0, 0.0])
    t = TargetCamera(cam_from_world=cam, K=K, spline_index=0, height=SIZE, width=SIZE, world_from_position=np.eye(4))
    mask = np.zeros((SIZE, SIZE), bool)
    mask[:, : SIZE // 2] = True
    rgb = np.random.default_rng(0).random((SIZE, SIZE, 3)).astype(np.float32) * mask[..., None]
    return TargetConditions(
        target=t, index=0, warp_rgb=rgb, warp_depth=np.where(mask, 2.0, 0.0).astype(np.float32), mask=mask,
        pixel_reliability=mask.astype(np.float32), coverage=0.5, omega_t=1.0, omega_i=0.5, residual_px=0.0,
        disagreement=0.0, gate=gate, fallback_rgb=np.full(3, 0.5, np.float32), reference_rgb=rgb,
        reference_cam_from_world=make_pose(np.eye(3), [0.3, 0.0, 0.0]))


def _cfg(root, **kw):
    return CompletionConfig(size=SIZE, diffusion=DiffusionConfig(checkpoint_dir=str(root), steps=3, **kw))


def test_conditioning_shapes_and_sampling(checkpoint):
    backend = DiffusionBackend(_cfg(checkpoint))
    cond = backend.conditioning(_conditions())
    assert tuple(cond.shape) == (1, 2 * LATENT + EXTRA_CHANNELS, SIZE // 2, SIZE // 2)
    assert torch.isfinite(cond).all()
    img, rel = backend.complete(_conditions())
    assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8
    assert rel.shape == (SIZE, SIZE) and rel.dtype == np.float32
    img2, _ = backend.complete(_conditions())
    np.testing.assert_array_equal(img, img2)  # seeded


def test_gated_conditions_change_the_tensor(checkpoint):
    backend = DiffusionBackend(_cfg(checkpoint))
    on = backend.conditioning(_conditions())
    off = backend.conditioning(_conditions(GateSample(False, False, False)))
    disp = slice(2 * LATENT, 2 * LATENT + 1)
    assert torch.all(off[:, disp] == 0) and torch.any(on[:, disp] != 0)
    assert not torch.allclose(on[:, 2 * LATENT + 2:], off[:, 2 * LATENT + 2:])  # pose embedding differs


def test_guidance_runs(checkpoint):
    img, _ = DiffusionBackend(_cfg(checkpoint, guidance_scale=2.0)).complete(_conditions())
    assert img.shape == (SIZE, SIZE, 3)


def test_identity_pose_plucker_has_zero_moment():
    K = intrinsics_from_fov(90.0, 8, 8)
    pl = plucker_rays(K, np.eye(4), None, (8, 8), 1.0)
    assert pl.shape == (6, 8, 8)
    np.testing.assert_allclose(pl[3:], 0.0)
    np.testing.assert_allclose(np.linalg.norm(pl[:3], axis=0), 1.0, rtol=1e-6)
    moved = plucker_rays(K, np.eye(4), make_pose(np.eye(3), [1.0, 0, 0]), (8, 8), 1.0)
    assert np.abs(moved[3:]).max() > 0.1


def test_missing_files_name_the_file(checkpoint, tmp_path):
    with pytest.raises(BackendUnavailableError, match="checkpoint_dir"):
        DiffusionBackend(CompletionConfig())
    with pytest.raises(BackendUnavailableError, match="unet"):
        DiffusionBackend(_cfg(tmp_path))
    import shutil
    broken = tmp_path / "ck"
    shutil.copytree(checkpoint, broken)
    (broken / "vae" / "diffusion_pytorch_model.safetensors").unlink()
    with pytest.raises(BackendUnavailableError, match="vae"):
        DiffusionBackend(_cfg(broken))
