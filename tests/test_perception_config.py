"""Perception config: defaults, TOML sections, per-scenario overrides and the checks on every field."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import fields, replace
from pathlib import Path

import pytest

from guider_viz.errors import ConfigError
from guider_viz.perception import (
    CandidateConfig,
    ClusterConfig,
    FilterConfig,
    FusionConfig,
    GeometryConfig,
    GripperConfig,
    PerceptionConfig,
    load_perception_config,
    parse_perception_config,
)
from guider_viz.perception.backends import BackendConfig
from guider_viz.robot import PANDA_MAX_OPENING_M

FAMILIES = [GeometryConfig, ClusterConfig, FilterConfig, FusionConfig, GripperConfig, CandidateConfig]


def test_defaults_follow_the_paper_and_the_panda():
    config = PerceptionConfig()
    assert (
        config.geometry.camera_range_m == 1.0
        and config.geometry.clearance_m == 0.01
        and config.geometry.workspace_radius_m == 1.0
    )
    assert config.gripper.max_opening_m == PANDA_MAX_OPENING_M == 0.08 and config.gripper.finger_width_m == 0.02
    assert config.saliency == BackendConfig() and config.segmentation.backend == "default"
    assert load_perception_config(None) == config


def test_every_field_has_a_comment():
    source = Path(__import__("guider_viz.perception.config", fromlist=["x"]).__file__).read_text()
    for cls in FAMILIES:
        block = source[source.index(f"class {cls.__name__}") :]
        block = block[: block.index("def __post_init__")]
        for f in fields(cls):
            line = next(row for row in block.splitlines() if row.strip().startswith(f"{f.name}:"))
            assert "#" in line, f"{cls.__name__}.{f.name} has no comment"


def test_toml_sections_and_scenarios(tmp_path):
    path = tmp_path / "perception.toml"
    path.write_text(
        "[topics]\ncolor = '/c'\n"  # other sections of a shared config are ignored here
        "[perception.geometry]\ncamera_range_m = 1.2\nclearance_m = 0.02\n"
        "[perception.saliency]\nbackend = 'u2net'\nweights = 'models/u2net.pth'\n"
        "[perception.gripper]\nangles = 12\n"
        "[perception.scenarios.tea.geometry]\nclearance_m = 0.01\n"
        "[perception.scenarios.tea.candidates]\nmax_regions_per_object = 2\n"
    )
    config = load_perception_config(path)
    assert config.geometry.camera_range_m == 1.2 and config.geometry.clearance_m == 0.02
    assert config.saliency.weights == tmp_path / "models" / "u2net.pth"
    assert config.gripper.angles == 12 and set(config.scenarios) == {"tea"}
    tea = config.for_scenario("tea")
    assert tea.geometry.clearance_m == 0.01 and tea.geometry.camera_range_m == 1.2
    assert tea.candidates.max_regions_per_object == 2 and tea.gripper.angles == 12 and not tea.scenarios
    assert config.for_scenario(None) is config
    with pytest.raises(ConfigError, match="no perception settings for scenario 'coffee'"):
        config.for_scenario("coffee")


def test_integers_are_accepted_for_floats():
    config = parse_perception_config({"geometry": {"camera_range_m": 2}})
    assert config.geometry.camera_range_m == 2.0 and isinstance(config.geometry.camera_range_m, float)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"geometry": {"camera_range": 1.0}}, "unknown settings \\['camera_range'\\]"),
        ({"geometry": {"camera_range_m": "far"}}, "expected float"),
        ({"gripper": {"angles": 7.5}}, "expected int"),
        ({"filtering": {"merge_by_cluster": 1}}, "expected bool"),
        ({"optics": {}}, "unknown sections \\['optics'\\]"),
        ({"geometry": 3}, "must be a table"),
        ({"geometry": {"clearance_m": -0.01}}, "clearance_m must be in"),
        ({"geometry": {"camera_range_m": 0}}, "camera_range_m must be > 0"),
        ({"gripper": {"opening_margin_m": 0.09}}, "opening_margin_m"),
        ({"fusion": {"saliency_weight": 0, "mask_weight": 0, "cluster_weight": 0}}, "positive sum"),
        ({"candidates": {"area_exponent": 2.0}}, "area_exponent"),
        ({"scenarios": {"tea": {"geometry": {"clearance": 0.01}}}}, "scenario 'tea'.*unknown settings"),
        ({"scenarios": {"tea": 1}}, "one table per scenario"),
        ({"saliency": {"weights": 3}}, "weights must be a path string"),
    ],
)
def test_bad_settings_are_config_errors(data, message):
    with pytest.raises(ConfigError, match=message):
        parse_perception_config(data)


def test_unreadable_or_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_perception_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[perception\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_perception_config(bad)
    flat = tmp_path / "flat.toml"
    flat.write_text("perception = 3\n")
    with pytest.raises(ConfigError, match="must be a table"):
        load_perception_config(flat)


@pytest.mark.parametrize("cls", FAMILIES, ids=[c.__name__ for c in FAMILIES])
def test_families_are_frozen_and_validated_on_replace(cls):
    config = cls()
    with pytest.raises(AttributeError):
        config.__setattr__(fields(cls)[0].name, 1)
    numeric = next(
        f
        for f in fields(cls)
        if isinstance(getattr(config, f.name), (int, float)) and not isinstance(getattr(config, f.name), bool)
    )
    with pytest.raises(ConfigError):
        replace(config, **{numeric.name: -1000})


def test_configs_and_the_cli_load_without_the_heavy_libraries():
    code = (
        "import sys, guider_viz.perception.cli, guider_viz.perception.config; "
        "heavy = [m for m in ('open3d', 'sklearn', 'yourdfpy', 'torch') if m in sys.modules]; print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
