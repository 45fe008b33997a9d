import pytest

from panoimager_ros.completion.config import CompletionConfig, CompletionKind, DiffusionConfig, InpaintMethod
from panoimager_ros.core.errors import ConfigError


def test_defaults_match_the_paper():
    cfg = CompletionConfig()
    assert cfg.num_targets == 16 and cfg.fov_deg == 90.0 and cfg.blend_sigma == 0.25
    assert cfg.edge_rel_thresh == 0.05 and cfg.backend is CompletionKind.WARP_INPAINT
    assert cfg.num_positions == 4


@pytest.mark.parametrize("kwargs, key", [
    ({"blend_sigma": 0.0}, "blend_sigma"),
    ({"blend_sigma": -1.0}, "blend_sigma"),
    ({"num_targets": 0}, "num_targets"),
    ({"fov_deg": 0.0}, "fov_deg"),
    ({"fov_deg": 180.0}, "fov_deg"),
    ({"size": 4}, "size"),
    ({"tau_R": 0.0}, "tau_R"),
    ({"backend": "diffusion"}, "backend"),
    ({"inpaint": "telea"}, "inpaint"),
    ({"edge_rel_thresh": 1.5}, "edge_rel_thresh"),
    ({"views_per_position": 0}, "views_per_position"),
])
def test_bad_values_raise_config_error_naming_the_key(kwargs, key):
    with pytest.raises(ConfigError, match=rf"config 'completion\.{key}'") as err:
        CompletionConfig(**kwargs)
    assert key in str(err.value)


def test_diffusion_config_validation():
    with pytest.raises(ConfigError, match="steps"):
        DiffusionConfig(steps=0)
    with pytest.raises(ConfigError, match="device"):
        DiffusionConfig(device="tpu")
    assert CompletionConfig(inpaint=InpaintMethod.NS).inpaint is InpaintMethod.NS


def test_num_positions_rounds_up():
    assert CompletionConfig(num_targets=5, views_per_position=2).num_positions == 3
