"""panoimager_ros.ros.config: validation, the ROS parameter file, and its agreement with NodeConfig."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest

from panoimager_ros.core.config_tree import flatten
from panoimager_ros.core.errors import ConfigError
from panoimager_ros.ros.config import (
    CompressedMode,
    ImageQos,
    NodeConfig,
    TriggerPolicy,
    check_pipeline_settings,
    field_comments,
    from_node_params,
    load_node_yaml,
    own_parameters,
    pipeline_config,
    prepare_output_dir,
    resolve_output_dir,
    root_topic,
)

REPO = Path(__file__).resolve().parents[2]
YAML = REPO / "config" / "panoimager.yaml"


def field_names() -> set[str]:
    return {f.name for f in dataclasses.fields(NodeConfig) if f.init and not f.name.startswith("_")}


def from_params(params: dict[str, typing.Any]) -> NodeConfig:
    """What the node does with parameter values: drop blank list entries, coerce to the field type."""
    return from_node_params(params)


def test_defaults_are_valid():
    cfg = NodeConfig()
    assert cfg.trigger_policy is TriggerPolicy.ON_FAILURE
    assert cfg.qos_image is ImageQos.AUTO and cfg.compressed is CompressedMode.AUTO
    assert 3 <= cfg.num_panoramas <= 6


@pytest.mark.parametrize("kwargs, key", [
    (dict(num_panoramas=2), "num_panoramas"),
    (dict(num_panoramas=7), "num_panoramas"),
    (dict(slam_status_type="twist"), "slam_status_type"),
    (dict(compressed="maybe"), "compressed"),
    (dict(slam_init_timeout=-1.0), "slam_init_timeout"),
    (dict(cooldown_s=-0.5), "cooldown_s"),
    (dict(min_rotation_deg=-5.0), "min_rotation_deg"),
    (dict(slam_init_timeout=float("inf")), "slam_init_timeout"),
    (dict(image_topics=[]), "image_topics"),
    (dict(render_height=4), "render_height"),
    (dict(qos_image="fastest"), "qos_image"),
    (dict(qos_depth=0), "qos_depth"),
    (dict(max_decoded_pixels=0), "max_decoded_pixels"),
])
def test_validation_errors_name_the_key(kwargs, key):
    with pytest.raises(ConfigError, match=f"config '{key}'") as info:
        NodeConfig(**kwargs)
    assert info.value.key == key
    bad = next(iter(kwargs.values()))
    if not isinstance(bad, list):
        assert str(bad) in str(info.value)  # the message shows the offending value


@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_num_panoramas_range_accepted(n):
    assert NodeConfig(num_panoramas=n).num_panoramas == n


def test_load_node_yaml_reads_the_shipped_file():
    params = load_node_yaml(YAML)
    assert params["num_panoramas"] == NodeConfig().num_panoramas
    assert params["trigger_policy"] == "on_failure"
    assert isinstance(params["image_topics"], list)


def test_yaml_keys_match_config_fields():
    keys = set(load_node_yaml(YAML))
    fields = field_names()
    assert keys - fields == set(), "yaml keys that are not NodeConfig fields"
    assert fields - keys == set(), "NodeConfig fields missing from config/panoimager.yaml"


def test_yaml_values_equal_the_defaults():
    """The shipped file documents the defaults: loading it gives NodeConfig()."""
    cfg = from_params(load_node_yaml(YAML))
    assert flatten(cfg) == flatten(NodeConfig())


def test_flatten_gives_ros_parameter_types():
    """Every value the node declares is a ROS parameter type (no enums, no None, no empty list issue)."""
    for key, value in flatten(NodeConfig()).items():
        assert isinstance(value, (bool, int, float, str, list)), key
        if isinstance(value, list):
            assert all(isinstance(v, str) for v in value) or all(type(v) is float for v in value), key  # one array type


def test_parameter_strings_coerce(tmp_path):
    cfg = from_params({"trigger_policy": "manual", "qos_image": 1, "num_panoramas": 3,
                       "pipeline_overrides": ["", "splat.iterations=30"], "slam_init_timeout": 0})
    assert cfg.trigger_policy is TriggerPolicy.MANUAL
    assert cfg.qos_image is ImageQos.RELIABLE
    assert cfg.pipeline_overrides == ["splat.iterations=30"]
    assert isinstance(cfg.slam_init_timeout, float)


def test_load_node_yaml_forms_and_errors(tmp_path):
    wild = tmp_path / "wild.yaml"
    wild.write_text("/**:\n  ros__parameters:\n    num_panoramas: 5\n")
    assert load_node_yaml(wild) == {"num_panoramas": 5}
    slash = tmp_path / "slash.yaml"
    slash.write_text("/panoimager:\n  ros__parameters:\n    cooldown_s: 1.0\n")
    assert load_node_yaml(slash) == {"cooldown_s": 1.0}
    other = tmp_path / "other.yaml"
    other.write_text("some_node:\n  ros__parameters:\n    x: 1\n")
    with pytest.raises(ConfigError, match=r"other\.yaml': no 'panoimager: ros__parameters") as info:
        load_node_yaml(other)
    assert "panoimager" in str(info.value)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(ConfigError, match=r"empty\.yaml': no 'panoimager: ros__parameters"):
        load_node_yaml(empty)
    assert load_node_yaml(other, node_name="some_node") == {"x": 1}


@pytest.mark.parametrize("value, expected", [
    (False, CompressedMode.FALSE), (True, CompressedMode.TRUE), ("False", CompressedMode.FALSE),
    ("auto", CompressedMode.AUTO), (" TRUE ", CompressedMode.TRUE),
])
def test_compressed_accepts_ros_booleans(value, expected):
    assert from_params({"compressed": value}).compressed is expected


@pytest.mark.parametrize("value, expected", [
    (0, ImageQos.SENSOR_DATA), (1, ImageQos.RELIABLE), (2, ImageQos.BEST_EFFORT), ("2", ImageQos.BEST_EFFORT),
    ("auto", ImageQos.AUTO), ("Reliable", ImageQos.RELIABLE), ("sensor_data", ImageQos.SENSOR_DATA),
])
def test_qos_image_names_and_legacy_numbers(value, expected):
    assert from_params({"qos_image": value}).qos_image is expected


def test_frames_parameters_reach_the_jobs_pipeline_config() -> None:
    cfg = from_params({"camera_height": 1.25, "base_from_camera": [0.1, 0.0, 0.4, 0.0, 0.0, 0.0, 1.0]})
    frames = pipeline_config(cfg).frames
    assert frames.camera_height == 1.25 and frames.base_from_camera == (0.1, 0.0, 0.4, 0.0, 0.0, 0.0, 1.0)
    later = from_params({"camera_height": 1.25, "pipeline_overrides": ["frames.camera_height=2.0"]})
    assert pipeline_config(later).frames.camera_height == 2.0  # pipeline_overrides come last, as documented
    with pytest.raises(ConfigError, match="camera_height"):
        from_params({"camera_height": -1.0})


@pytest.mark.parametrize("params, key, allowed", [
    ({"preset": "fastest"}, "preset", "fast, default, quality"),
    ({"prior": "colmap"}, "prior", "classical"),
    ({"completion": "magic"}, "completion", "warp_inpaint"),
    ({"pipeline_overrides": ["splat.iterationz=3"]}, "pipeline_overrides", "splat.iterations"),
    ({"pipeline_overrides": ["splat.iterations"]}, "pipeline_overrides", "key=value"),
    ({"pipeline_overrides": ["splat.iterations=many"]}, "pipeline_overrides", "splat.iterations"),
    ({"base_from_camera": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}, "base_from_camera", "non-zero quaternion"),
    ({"base_from_camera": [0.0, 1.0]}, "base_from_camera", "7 finite numbers"),
])
def test_pipeline_settings_are_checked_naming_the_parameter(params, key, allowed):
    with pytest.raises(ConfigError, match=f"config '{key}'") as info:
        check_pipeline_settings(from_params(params))
    assert info.value.key == key and allowed in str(info.value)


def test_pipeline_settings_give_the_working_height():
    assert check_pipeline_settings(NodeConfig()).max_pano_height == 256  # preset fast
    cfg = from_params({"preset": "default", "pipeline_overrides": ["max_pano_height=128"]})
    assert check_pipeline_settings(cfg).max_pano_height == 128


def test_output_dir_is_created_and_checked(tmp_path):
    assert prepare_output_dir(tmp_path / "a" / "b").is_dir()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="config 'output_dir'") as info:
        prepare_output_dir(blocker / "sub")
    assert info.value.key == "output_dir" and str(blocker) in str(info.value)


def test_every_field_has_a_description():
    comments = field_comments()
    assert set(comments) == field_names()
    assert all(len(text) > 8 for text in comments.values())
    assert "3-6" in comments["num_panoramas"]


@pytest.mark.parametrize("kwargs, key", [
    (dict(preset="turbo"), "preset"), (dict(prior="nonsense"), "prior"), (dict(completion="magic"), "completion"),
    (dict(trigger_policy="sometimes"), "trigger_policy"), (dict(prior="nonsense", preset="turbo"), "preset"),
])
def test_enum_fields_refuse_unknown_names_on_construction(kwargs, key):
    with pytest.raises(ConfigError, match=f"config '{key}'") as info:
        NodeConfig(**kwargs)
    assert info.value.key == key and repr(kwargs[key]) in str(info.value)


def test_enum_fields_hold_members():
    from msg_adapters.slam_status import SlamStatusType
    from panoimager_ros.completion.config import CompletionKind
    from panoimager_ros.core.presets import Preset
    from panoimager_ros.prior.kinds import PriorKind

    cfg = NodeConfig(preset="default", prior="oracle", completion="none", slam_status_type="bool")
    assert (cfg.preset, cfg.prior, cfg.completion) == (Preset.DEFAULT, PriorKind.ORACLE, CompletionKind.NONE)
    assert cfg.slam_status_type is SlamStatusType.BOOL
    hints = typing.get_type_hints(NodeConfig)
    for key in ("preset", "prior", "completion", "slam_status_type", "trigger_policy", "qos_image", "compressed"):
        assert isinstance(getattr(NodeConfig(), key), hints[key])
    assert flatten(cfg)["preset"] == "default"  # the ROS parameter value stays the string


def test_pipeline_config_is_the_preset_with_the_node_settings():
    from panoimager_ros.core.config import make_config
    from panoimager_ros.ros.config import pipeline_config

    cfg = from_params({"preset": "quality", "prior": "oracle", "pipeline_overrides": ["splat.iterations=7", " "]})
    pcfg = pipeline_config(cfg, num_panoramas=3)
    expected = make_config("quality", None, ["splat.iterations=7", "num_panoramas=3"], "oracle", "warp_inpaint")
    assert flatten(pcfg) == flatten(expected)
    with pytest.raises(ConfigError, match="config 'pipeline_overrides'") as info:  # validated at start, naming the parameter and the full key
        check_pipeline_settings(from_params({"pipeline_overrides": ["splat.iterations=0"]}))
    assert info.value.key == "pipeline_overrides" and "splat.iterations" in str(info.value)


def test_output_dir_expands_ros_home_and_the_home_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "rh"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert resolve_output_dir("$ROS_HOME/panoimager") == tmp_path / "rh" / "panoimager"
    assert resolve_output_dir("${ROS_HOME}/x") == tmp_path / "rh" / "x"
    assert resolve_output_dir("~/maps") == tmp_path / "home" / "maps"
    monkeypatch.delenv("ROS_HOME")
    assert resolve_output_dir(NodeConfig().output_dir) == tmp_path / "home" / ".ros" / "panoimager"  # rcl's default
    monkeypatch.chdir(tmp_path)
    assert resolve_output_dir("rel") == tmp_path / "rel"  # absolute: the log says where jobs go
    assert prepare_output_dir("$ROS_HOME/made").is_dir() and (tmp_path / "home" / ".ros" / "made").is_dir()


def test_default_topics_are_relative_and_the_yaml_applies_to_any_node():
    cfg = NodeConfig()
    assert not any(t.startswith("/") for t in [*cfg.image_topics, cfg.slam_status_topic])
    assert root_topic("camera/pano/image_raw") == root_topic("/camera/pano/image_raw") == "/camera/pano/image_raw"
    import yaml

    assert list(yaml.safe_load(YAML.read_text())) == ["/**"]
    assert load_node_yaml(YAML, node_name="any_name")["num_panoramas"] == NodeConfig().num_panoramas


def test_parameters_the_node_does_not_own_are_told_apart():
    assert own_parameters(["use_sim_time", "cooldown_s", "qos_overrides./x.depth"]) == (
        ["cooldown_s"], ["use_sim_time", "qos_overrides./x.depth"])
    with pytest.raises(ConfigError, match="use_sim_time.*not a parameter of the panoimager node"):
        from_node_params({"use_sim_time": True})
    with pytest.raises(ConfigError, match="qos_status.*best_effort"):
        NodeConfig(qos_status="fast")
