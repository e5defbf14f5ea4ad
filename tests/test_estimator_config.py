"""Estimator settings files (estimator/config.py): the shipped files load, and bad values are rejected
with one line naming the file and the key; here the `[calibration]` table of `kinetic-adaptive`."""

from __future__ import annotations

import dataclasses

import pytest

from ridelog.errors import ConfigError
from ridelog.estimator.calibration.adaptive import KineticAdaptive
from ridelog.estimator.config import CalibrationSettings, load_settings
from ridelog.estimator.registry import make_estimator
from ridelog.paths import ESTIMATOR_DIR

SHIPPED = sorted(ESTIMATOR_DIR.glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_files_load_with_the_default_calibration(path):
    """Every shipped file calibrates as the defaults say; the whole-log pass's noise model, initial σ and lag,
    and kinetic-full-adaptive's speed and knots, are chosen per file (docs/estimators.md, docs/kinetic-full.md),
    the wheel states' noise only where the wheel motion is /wheel/state's."""
    settings = load_settings(path)
    smoother = ("smoother_noise", "smoother_constant_speed", "smoother_initial_sigma", "smoother_lag", "initial_law",
                "speed_from_delay", "register_knot_samples")  # the last two: kinetic-full-adaptive's runs
    cal = settings.calibration
    assert dataclasses.replace(cal, **{k: getattr(CalibrationSettings(), k) for k in smoother}) == CalibrationSettings()
    assert KineticAdaptive.calibration == CalibrationSettings()
    assert cal.smoother_noise == "filter" or settings.wheel_motion.source == "wheel-state"
    e = make_estimator("kinetic-adaptive", settings)
    assert e.calibration == settings.calibration and e.parameters == ("W_A", "M_B", "I_yy")
    assert e.config == settings.kinetic


def test_a_calibration_table_configures_the_adaptive_filter(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("""
[calibration]
parameters = ["I_yy", "W_A"]
prior_sigma = 0.3
checkpoint_every = 5
checkpoint_growth = 1.0
consider = false
""")
    settings = load_settings(path)
    cal = settings.calibration
    assert (cal.parameters, cal.prior_sigma, cal.checkpoint_every, cal.checkpoint_growth, cal.consider) == (
        ("I_yy", "W_A"), 0.3, 5, 1.0, False)
    assert cal.grid_frames == CalibrationSettings().grid_frames  # the keys not given keep their defaults
    e = make_estimator("kinetic-adaptive", settings)
    assert e.parameters == ("I_yy", "W_A") and e.calibration is cal
    assert KineticAdaptive.calibration == CalibrationSettings()  # the class default is untouched


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ('parameters = ["W_A", "K_f"]', "calibration.parameters: unknown parameter 'K_f' (known: W_A, M_B, I_yy)"),
        ("parameters = []", "calibration.parameters: no parameter to calibrate (choose from W_A, M_B, I_yy)"),
        ('parameters = ["M_B", "M_B"]', "calibration.parameters: a parameter named twice in ['M_B', 'M_B']"),
        ('parameters = "W_A"', "calibration.parameters: Input should be a valid tuple (got 'W_A')"),
        ("prior_sigma = -0.5", "calibration.prior_sigma: Input should be greater than 0 (got -0.5)"),
        ("prior_sigma = 0.0", "calibration.prior_sigma: Input should be greater than 0 (got 0.0)"),
        ("prior_sigma = nan", "calibration.prior_sigma: Input should be a finite number (got nan)"),
        ("bound = -1.0", "calibration.bound: Input should be greater than 0 (got -1.0)"),
        ("priorsigma = 0.5", "calibration.priorsigma: unknown key"),
        ("starts = 0", "calibration.starts: Input should be greater than or equal to 1 (got 0)"),
        ("starts = 1.5", "calibration.starts: Input should be a valid integer, got a number with a fractional part (got 1.5)"),
        ("checkpoint_every = 0", "calibration.checkpoint_every: Input should be greater than or equal to 1 (got 0)"),
        ("checkpoint_growth = 0.5", "calibration.checkpoint_growth: Input should be greater than or equal to 1 (got 0.5)"),
        ('consider = "yes"', "calibration.consider: Input should be a valid boolean (got 'yes')"),
        ('smoother_noise = "wheel"', "calibration.smoother_noise: Input should be 'filter' or 'wheel-states' (got 'wheel')"),
        ("wheel_state_variance_ratio = [1e-5, -1e-4, 1e-5, 1e-4]",
         "calibration.wheel_state_variance_ratio: wheel_state_variance_ratio values must be >= 0"),
        ("wheel_state_variance_ratio = [1e-5, 1e-4]",
         "calibration.wheel_state_variance_ratio.2: Field required (and 1 more)"),
        ("smoother_constant_speed = 1", "calibration.smoother_constant_speed: Input should be a valid boolean (got 1)"),
        ('initial_law = "rest"', "calibration.initial_law: Input should be 'settings' or 'stationary' (got 'rest')"),
    ],
)
def test_bad_calibration_values_name_the_key_and_file(tmp_path, table, expected):
    path = tmp_path / "bad.toml"
    path.write_text(f"[calibration]\n{table}\n")
    with pytest.raises(ConfigError) as info:
        load_settings(path)
    message = str(info.value)
    assert message == f"{path}: {expected}"
    assert "\n" not in message


def test_the_stationary_prior_excludes_a_smoother_initial_sigma(tmp_path):
    path = tmp_path / "both.toml"
    path.write_text('[calibration]\ninitial_law = "stationary"\nsmoother_initial_sigma = [1e-3, 1e-3, 1e-3, 1e-3, 0.5]\n')
    with pytest.raises(ConfigError) as info:
        load_settings(path)
    assert str(info.value).startswith(f"{path}: ") and "smoother_initial_sigma cannot be set as well" in str(info.value)
    assert "\n" not in str(info.value)


def test_an_unknown_table_is_named(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[kinetic-adaptive]\nprior_sigma = 0.5\n")
    with pytest.raises(ConfigError, match=r"bad.toml: kinetic-adaptive: unknown key$"):
        load_settings(path)


@pytest.mark.parametrize("make,expected", [
    (lambda p: None, r"settings.toml: estimator settings file not found$"),
    (lambda p: p.mkdir(), r"settings.toml: is a directory, not an estimator settings file$"),
    (lambda p: p.write_bytes(b"\x00\x9f\x92\x96"), r"settings.toml: not a TOML text file \(not UTF-8 at byte 1\)$"),
    (lambda p: p.write_text("[kinetic\n"), r"settings.toml: not valid TOML: .*\(at line 1, column 9\)$"),
])
def test_an_unreadable_settings_file_is_one_line_naming_it(tmp_path, make, expected):
    path = tmp_path / "settings.toml"
    make(path)
    with pytest.raises(ConfigError, match=expected) as info:
        load_settings(path)
    assert "\n" not in str(info.value)


def test_one_toml_loader_below_everything():
    """Scenarios and settings read TOML through ridelog.toml_files, which needs nothing of ridelog but its errors."""
    import ast
    import inspect

    import ridelog.estimator.config
    import ridelog.recorder.scenario
    import ridelog.toml_files

    tree = ast.parse(inspect.getsource(ridelog.toml_files))
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    imported |= {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    assert {name for name in imported if name.startswith("ridelog")} == {"ridelog.errors"}
    for module in (ridelog.estimator.config, ridelog.recorder.scenario):
        source = inspect.getsource(module)
        assert "read_toml(" in source and ".read_text(" not in source and "tomllib.load(" not in source


def test_the_wheel_state_noise_needs_the_wheel_states(tmp_path):
    """The whole-log pass's wheel-state noise model is the errors of /wheel/state (Section 4.1): with
    the wheel motion from the accelerometers the settings are rejected in one line."""
    path = tmp_path / "acc.toml"
    path.write_text('[wheel_motion]\nsource = "accelerometer"\n\n[calibration]\nsmoother_noise = "wheel-states"\n')
    with pytest.raises(ConfigError) as info:
        make_estimator("kinetic-adaptive", load_settings(path))
    assert str(info.value) == ('calibration: smoother_noise = "wheel-states" needs wheel_motion.source = "wheel-state" '
                               '(the wheel motion here comes from the accelerometers)')
    path.write_text('[wheel_motion]\nsource = "wheel-state"\n\n[calibration]\nsmoother_noise = "wheel-states"\n')
    e = make_estimator("kinetic-adaptive", load_settings(path))
    assert e.calibration.smoother_noise == "wheel-states"
    assert e.calibration.wheel_state_variance_ratio == (1e-5, 1e-4, 1e-5, 1e-4)  # the paper's c (Section 4.1)
