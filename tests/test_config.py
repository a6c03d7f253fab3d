"""Vehicle TOML loading and validation: one clear ConfigError naming file and key."""

import pytest

from coaxjax import VehicleParams
from coaxjax.config import ConfigError, load_vehicle, resolve_path


def _write(tmp_path, body):
    path = tmp_path / "v.toml"
    path.write_text(body)
    return path


def test_shipped_vehicle_equals_default():
    assert load_vehicle(resolve_path("coax", "vehicle")) == VehicleParams.default()


def test_override_keeps_other_defaults(tmp_path):
    v = load_vehicle(_write(tmp_path, "[vehicle]\nmass = 0.4\n"))
    assert v.mass == 0.4 and v.Ixx == VehicleParams.default().Ixx


@pytest.mark.parametrize(
    "body, key, fragment",
    [
        ("[vehicle]\nmas = 0.4\n", "vehicle.mas", "unknown key"),
        ("[vehicle]\nmass = 'heavy'\n", "vehicle.mass", "must be a number"),
        ("[vehicle]\nmass = -0.3\n", "vehicle.mass", "must be > 0"),
        ("[vehicle]\nIxx = 0.0\n", "vehicle.Ixx", "must be > 0"),
        ("[vehicle]\nIzz = nan\n", "vehicle.Izz", "must be finite"),
        ("[vehicle]\nk_star = inf\n", "vehicle.k_star", "must be finite"),
        ("[vehicle]\ndrag_xy = -1.0\n", "vehicle.drag_xy", "must be >= 0"),
        ("[vehicle]\nmass = true\n", "vehicle.mass", "must be a number"),
        ("[vehicel]\nmass = 0.3\n", "vehicel", "unknown key"),
        ("[vehicle\nmass = 0.3\n", "", "invalid TOML"),
    ],
)
def test_bad_vehicle_files(tmp_path, body, key, fragment):
    path = _write(tmp_path, body)
    with pytest.raises(ConfigError) as info:
        load_vehicle(path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg and fragment in msg
    assert info.value.key == key


def test_missing_file():
    with pytest.raises(ConfigError, match="file not found"):
        load_vehicle("/nonexistent/vehicle.toml")
