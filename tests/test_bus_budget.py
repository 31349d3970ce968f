"""The bus budget: frame sizes on the wire and configurations refused before anything moves."""
import pytest

from firmware_bridge.bus_budget import bus_load, frame_bits
from hil.config import ConfigError, load_config

from conftest import CONFIGS, run_configs


def test_frame_bits():
    assert frame_bits(8, worst_case=False) == 111 and frame_bits(8) == 135
    assert frame_bits(0, worst_case=False) == 47 and frame_bits(0) == 55
    load = bus_load([8, 8] * 2, 1000.0, 1_000_000)
    assert load.load == pytest.approx(0.54) and load.nominal_load == pytest.approx(0.444)


def _seven_joints(tmp_path, rate_hz):
    text = (CONFIGS / "two_link_pd.toml").read_text()
    head, _, _ = text.partition("[[joints]]")
    joints = "".join(f'[[joints]]\nname = "j{i}"\ncan_id = {i + 1}\nmotor = "AK70-10"\n\n' for i in range(7))
    body = text[text.index("[controller]"):]
    path = tmp_path / "seven.toml"
    path.write_text(head.replace("rate_hz = 1000.0", f"rate_hz = {rate_hz}") + joints + body)
    return path


def test_seven_mit_joints_at_1khz_on_one_classical_bus_are_refused(tmp_path):
    with pytest.raises(ConfigError) as err:
        load_config(_seven_joints(tmp_path, 1000.0))
    text = str(err.value)
    assert ("bus: can0 (inproc:hil0): 7 joints at 1000 Hz need 1.89 Mbit/s worst case, 189% of 1 Mbit/s (limit 80%): "
            "lower loop.rate_hz to 423 Hz or less, or put at most 2 joints on this bus and the others on more [[buses]]") in text
    # at 400 Hz the bus budget passes, and the next check (the model's joint count) speaks
    with pytest.raises(ConfigError, match="model 'two_link' has 2 joints but 7"):
        load_config(_seven_joints(tmp_path, 400.0))


def test_the_shipped_configs_fit(tmp_path):
    paths = run_configs()
    assert len(paths) >= 10
    for path in paths:
        cfg = load_config(path)
        for bus in cfg.buses:
            assert bus.link.load(bus, cfg.loop.rate_hz, *cfg.on_bus(bus)) <= 0.8, (path, bus.name)
