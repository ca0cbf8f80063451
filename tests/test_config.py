"""Setup files: the shipped ones load, and a bad one names the file, the field and the value."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.ur.params import UrLinkParams
from sparkd.setup.config import CONFIGS, ConfigError, Setup, load_setup, load_trajectory
from sparkd.wiring.robot import open_ur_arms
from tests.support.configs import copy_configs


def test_shipped_setup_holds_the_published_ur5e_figures(setup: Setup) -> None:
    robot = setup.robot
    assert list(robot.column("torque_max_nm")) == [150, 150, 150, 28, 28, 28]
    assert all(j.speed_max_rad_s == pytest.approx(3.14159, abs=1e-5) for j in robot.joints)
    assert list(robot.column("d_m")) == [0.1625, 0, 0, 0.1333, 0.0997, 0.0996]
    assert robot.tool.stroke_m == 0.085
    assert setup.leader.scale == 0.5 and setup.leader.encoder_bits == 14
    assert [a.name for a in setup.scene.arms] == ["left", "right"]
    assert robot.column("mass_kg").flags.writeable is False


def _copy_configs(tmp_path: Path) -> Path:
    return copy_configs(tmp_path).parent


def test_a_bad_value_names_file_field_and_value(tmp_path: Path) -> None:
    d = _copy_configs(tmp_path)
    text = (d / "ur5e.toml").read_text().replace("torque_max_nm = 28.0", "torque_max_nm = -28.0", 1)
    (d / "ur5e.toml").write_text(text)
    with pytest.raises(ConfigError) as e:
        load_setup(d / "sim.toml")
    assert str(e.value).startswith(f"{d / 'ur5e.toml'}: joints[3].torque_max_nm:")
    assert "-28.0" in str(e.value)


@pytest.mark.parametrize(
    ("override", "named"),
    [("force_max_n = 3.0",
      "force: overrides of preset 'sparkd': force force_max_n (3.0 N) must exceed "
      "force_min_n (5.0 N)"),
     ('force_source = "elbow"',
      "force.overrides.force_source: Input should be 'ft' or 'joint_torque' (got 'elbow')"),
     ("compliance_m_per_n = -1.0",
      "force.overrides.compliance_m_per_n: must be a finite number in [0, 0.05] m/N (got -1.0)"),
     ("stiffness = 1.0", "force.overrides.stiffness: Extra inputs are not permitted (got 1.0)")],
)  # fmt: skip
def test_a_bad_force_override_is_refused_when_the_setup_loads(
    tmp_path: Path, override: str, named: str
) -> None:
    d = _copy_configs(tmp_path)
    text = (
        d / "sim.toml"
    ).read_text() + f"\n[force]\nenabled = true\noverrides = {{ {override} }}\n"
    (d / "sim.toml").write_text(text)
    with pytest.raises(ConfigError) as e:
        load_setup(d / "sim.toml")
    assert str(e.value) == f"{d / 'sim.toml'}: {named}"


def test_an_unknown_or_missing_field_is_named(tmp_path: Path) -> None:
    d = _copy_configs(tmp_path)
    text = (d / "sim.toml").read_text().replace("tool_force_n = 150.0", "tool_forse_n = 150.0")
    text = text.replace("top_z_m = 0.75\n", "")
    (d / "sim.toml").write_text(text)
    with pytest.raises(ConfigError) as e:
        load_setup(d / "sim.toml")
    msg = str(e.value)
    assert "scene.protective_stop.tool_forse_n: Extra inputs are not permitted" in msg
    assert "scene.table.top_z_m: Field required" in msg


def test_unreadable_files_get_one_clear_line(tmp_path: Path) -> None:
    (tmp_path / "broken.toml").write_text("robot = [unclosed\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: not valid TOML"):
        load_setup(tmp_path / "broken.toml")
    with pytest.raises(ConfigError, match=r"nowhere\.toml: no such file"):
        load_setup(tmp_path / "nowhere.toml")


def test_a_trajectory_with_mismatched_keyframes_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "t.toml"
    path.write_text("[left]\nt_s = [0.0, 1.0]\nq_rad = [[0, 0, 0, 0, 0, 0]]\n")
    with pytest.raises(ConfigError, match="left: q_rad has 1 rows for 2 times"):
        load_trajectory(path)


def test_the_lab_example_describes_two_real_arms() -> None:
    lab = load_setup(CONFIGS / "lab.example.toml")
    assert lab.ur is not None
    assert {n: str(a.host) for n, a in lab.ur.arms.items()} == {
        "left": "192.168.1.101", "right": "192.168.1.102",
    }  # fmt: skip
    assert lab.ur.arms["left"].payload_kg == lab.robot.tool.mass_kg
    assert lab.ur.arms["left"].tcp_pose[2] == lab.robot.tool.tcp_offset_m
    assert lab.ports.leader["left"].startswith("/dev/serial/by-id/")


def test_a_bad_controller_address_is_named(tmp_path: Path) -> None:
    d = _copy_configs(tmp_path)
    text = (d / "sim.toml").read_text().replace('host = "127.0.0.3"', 'host = "127.0.0.300"')
    (d / "sim.toml").write_text(text)
    with pytest.raises(ConfigError) as e:
        load_setup(d / "sim.toml")
    assert "ur.arms.right.host" in str(e.value) and "127.0.0.300" in str(e.value)


async def test_backend_ur_needs_every_arm_in_the_ur_table(setup: Setup) -> None:
    with pytest.raises(ConfigError, match=r"\[ur\] table"):
        await open_ur_arms(setup.model_copy(update={"ur": None}))
    one = UrLinkParams(arms={"left": setup.ur.arms["left"]})  # type: ignore[union-attr]
    with pytest.raises(ConfigError, match="no entry for: right"):
        await open_ur_arms(setup.model_copy(update={"ur": one}))
