"""Built-in files and user paths (coaxjax.resources): a bare name is a shipped file, anything
else resolves against the current directory, never the source tree."""

from __future__ import annotations

import shutil

import pytest

from coaxjax.config import ConfigError, load_scenario
from coaxjax.resources import builtin_dir, config_dir, resolve_path, resolve_sweep
from coaxjax.sweep import load_sweep


def test_bare_names_are_builtin_files():
    assert resolve_path("coax", "vehicle") == config_dir("vehicle") / "coax.toml"
    assert resolve_path("paper", "scenarios").is_file()
    assert resolve_sweep("smoke") == builtin_dir("sweeps") / "smoke.toml"
    assert load_sweep("smoke").name == "smoke"
    with pytest.raises(ValueError, match="unknown built-in folder"):
        builtin_dir("notebooks")


def test_user_paths_resolve_against_the_current_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # a .toml name is the user's even where a built-in of that name exists
    assert resolve_path("paper.toml", "scenarios").resolve() == tmp_path / "paper.toml"
    with pytest.raises(ConfigError, match=r"^paper\.toml: file not found$"):
        load_scenario("paper.toml")
    (tmp_path / "coax").write_text("[vehicle]\nmass = 0.5\n")  # an existing path beats a name
    assert resolve_path("coax", "vehicle").resolve() == tmp_path / "coax"
    with pytest.raises(ConfigError, match=r"^smoke\.toml: file not found$"):
        load_sweep("smoke.toml")


def test_scenario_gains_file_is_relative_to_the_current_directory(tmp_path, monkeypatch):
    shutil.copy(config_dir("gains") / "pd.toml", tmp_path / "mine.toml")
    (tmp_path / "sc.toml").write_text('[scenario]\nduration = 1.0\ngains = "mine.toml"\n')
    monkeypatch.chdir(tmp_path)
    assert load_scenario("sc.toml").gains == "mine.toml"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    with pytest.raises(ConfigError, match="scenario.gains: no gains file mine.toml"):
        load_scenario(tmp_path / "sc.toml")
