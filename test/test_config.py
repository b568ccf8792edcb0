import pytest
import yaml

from sginit_ros import config as cfg
from test.conftest import REPO


def test_defaults_equal_params_yaml():
    text = (REPO / "config" / "params.yaml").read_text()
    data = yaml.safe_load(text)
    assert cfg.to_dict(cfg.SginitConfig()) == data["vo_node"]["ros__parameters"]
    assert cfg.load_yaml(REPO / "config" / "params.yaml") == cfg.SginitConfig()


def test_dump_and_load_round_trip(tmp_path):
    c = cfg.from_flat({"frontend.ba_downsample": 4, "input.image_topic": "/cam"})
    path = tmp_path / "c.yaml"
    path.write_text(cfg.dump_yaml(c))
    assert cfg.load_yaml(path) == c
    path.write_text(cfg.dump_yaml(c, ros_params=False))
    assert cfg.load_yaml(path) == c


def test_unknown_key_rejected():
    with pytest.raises(cfg.ConfigError, match="unknown configuration key 'frontend.nope'"):
        cfg.from_flat({"frontend.nope": 1})
    with pytest.raises(cfg.ConfigError, match="unknown"):
        cfg.from_dict({"frontend": {"image_height": {"x": 1}}})


@pytest.mark.parametrize("key,value", [("frontend.image_height", "192"), ("input.compressed", 1),
                                       ("replay_rate", "fast"), ("frames.base_from_camera", 3.0),
                                       ("frontend.ba_downsample", 2.5)])
def test_ill_typed_values_rejected(key, value):
    with pytest.raises(cfg.ConfigError, match=key.replace(".", r"\.")):
        cfg.from_flat({key: value})


def test_int_accepted_for_float():
    assert cfg.from_flat({"replay_rate": 1}).replay_rate == 1.0


def test_exponent_without_dot_read_as_float(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("frontend:\n  huber_px: 1e-4\n  photo_sigma: 5E1\n")  # strings to PyYAML (YAML 1.1)
    c = cfg.load_yaml(path)
    assert (c.frontend.huber_px, c.frontend.photo_sigma) == (1e-4, 50.0)
    with pytest.raises(cfg.ConfigError, match="huber_px"):
        cfg.from_flat({"frontend.huber_px": "0.5"})  # a quoted number stays a string


def test_range_checks():
    with pytest.raises(cfg.ConfigError, match="multiples"):
        cfg.from_flat({"frontend.image_height": 190})
    with pytest.raises(cfg.ConfigError, match="replay_rate"):
        cfg.from_flat({"replay_rate": -1.0})
    with pytest.raises(cfg.ConfigError, match="device"):
        cfg.from_flat({"device": "tpu"})
    with pytest.raises(cfg.ConfigError, match="engine_threads"):
        cfg.from_flat({"engine_threads": -1})
    with pytest.raises(cfg.ConfigError, match="flow_recompute_window"):
        cfg.from_flat({"frontend.flow_recompute_window": -2})
    with pytest.raises(cfg.ConfigError, match="motion_filter_preset must be ultrafast, fast, medium or auto"):
        cfg.from_flat({"frontend.motion_filter_preset": "slow"})
    with pytest.raises(cfg.ConfigError, match="flow_preset must be ultrafast, fast or medium"):
        cfg.from_flat({"frontend.flow_preset": "auto"})
    with pytest.raises(cfg.ConfigError, match="flow_residual_preset must be"):
        cfg.from_flat({"frontend.flow_residual_preset": "auto"})
    with pytest.raises(cfg.ConfigError, match="min_keyframe_gap must be positive"):
        cfg.from_flat({"frontend.min_keyframe_gap": 0})
    with pytest.raises(cfg.ConfigError, match="must not exceed"):
        cfg.from_flat({"frontend.min_keyframe_gap": 5})
    with pytest.raises(cfg.ConfigError, match="init.priors_precision must be one of auto, fp32, bf16"):
        cfg.from_flat({"init.priors_precision": "fp16"})
    with pytest.raises(cfg.ConfigError, match="depth_scale_weight must be >= 0"):
        cfg.from_flat({"frontend.depth_scale_weight": float("nan")})
    for gain in (float("nan"), -0.1, 1.5):
        with pytest.raises(cfg.ConfigError, match=r"scale_anchor_gain must be in \[0, 1\]"):
            cfg.from_flat({"frontend.scale_anchor_gain": gain})


def test_params_file_for_other_node_rejected(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("other_node:\n  ros__parameters:\n    device: cpu\n")
    with pytest.raises(cfg.ConfigError, match="other_node"):
        cfg.load_yaml(p)


def test_bad_yaml_names_file(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("vo_node: [unclosed\n")
    with pytest.raises(cfg.ConfigError, match="broken.yaml"):
        cfg.load_yaml(p)


def test_rviz_config_shows_the_topics_vo_node_publishes():
    import yaml

    rviz = yaml.safe_load((REPO / "config" / "vo.rviz").read_text())
    topics = {d["Topic"]["Value"] for d in rviz["Visualization Manager"]["Displays"] if "Topic" in d}
    assert {"/vo_node/odometry", "/vo_node/path", "/vo_node/keyframe_depth"} <= topics
    assert rviz["Visualization Manager"]["Global Options"]["Fixed Frame"] == cfg.SginitConfig().frames.odom_frame


def test_docs_config_has_one_row_per_field_with_its_default():
    """docs/CONFIG.md is the reference of the tree: every field once, with the code's default."""
    import re
    from pathlib import Path

    rows = {}
    for line in (Path(__file__).resolve().parents[1] / "docs" / "CONFIG.md").read_text().splitlines():
        m = re.match(r"\| `([a-z_.]+)` \| `([^`]*)` \|", line)
        if m:
            assert m.group(1) not in rows, f"{m.group(1)} twice"
            rows[m.group(1)] = m.group(2)
    fields = cfg.flatten(cfg.SginitConfig())
    assert sorted(rows) == sorted(fields)
    for name, value in fields.items():
        written = rows[name]
        if isinstance(value, list):
            assert [float(v) for v in written.strip("[]").split(",")] == value, name
        elif isinstance(value, bool):
            assert written == str(value).lower(), name
        elif isinstance(value, str):
            assert written == (value or "''"), name
        else:
            assert float(written) == value, name
