"""The acquisition's setup state file goes to a state folder, never beside the (maybe tracked) setup."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from musclemon.acquisition.setup_store import SetupStore, default_state_dir, state_path_for

from helpers.paths import EXAMPLE_SETUP


def _checkout(tmp_path: Path) -> Path:
    """A setup file inside a folder standing for a git checkout (examples/bed.toml)."""
    d = tmp_path / "checkout" / "examples"
    d.mkdir(parents=True)
    shutil.copyfile(EXAMPLE_SETUP, d / "bed.toml")
    return d / "bed.toml"


def test_state_goes_to_the_state_dir_not_beside_the_setup(tmp_path, _state_dir):
    setup = _checkout(tmp_path)
    store = SetupStore(setup)
    assert sorted(p.name for p in setup.parent.iterdir()) == ["bed.toml"], "nothing written beside the setup"
    assert store.state_path.parent == _state_dir and store.state_path.exists()
    assert store.state_path.name.startswith("bed.toml.") and store.state_path.name.endswith(".state.json")
    doc = json.loads(store.state_path.read_text())
    assert doc["setup"] == str(setup.resolve()) and doc["revision"] == 0
    store.accept(setup.read_text().replace("body_mass_kg = 70.0", "body_mass_kg = 71.0"), origin="test")
    assert SetupStore(setup).revision == 1, "the revision survives a restart"


def test_two_beds_with_the_same_file_name_keep_separate_states(tmp_path):
    a, b = tmp_path / "a" / "bed.toml", tmp_path / "b" / "bed.toml"
    assert state_path_for(a) != state_path_for(b)
    assert state_path_for(a) == state_path_for(a)


def test_state_dir_flag_beats_the_environment(tmp_path, _state_dir):
    setup = _checkout(tmp_path)
    own = tmp_path / "own-state"
    store = SetupStore(setup, state_dir=own)
    assert store.state_path.parent == own and store.state_path.exists()
    assert not any(_state_dir.iterdir())


def test_default_order_env_systemd_xdg_home(tmp_path, monkeypatch):
    monkeypatch.setenv("MUSCLEMON_STATE_DIR", str(tmp_path / "env"))
    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path / "systemd"))
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    assert default_state_dir() == tmp_path / "env"
    monkeypatch.delenv("MUSCLEMON_STATE_DIR")
    assert default_state_dir() == tmp_path / "systemd"
    monkeypatch.delenv("STATE_DIRECTORY")
    assert default_state_dir() == tmp_path / "xdg" / "musclemon"
    monkeypatch.setenv("XDG_STATE_HOME", "relative/path")  # the XDG spec says to ignore it
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_state_dir() == tmp_path / "home" / ".local" / "state" / "musclemon"


def test_a_state_file_left_beside_the_setup_by_an_older_version_is_read_once(tmp_path):
    setup = _checkout(tmp_path)
    SetupStore(setup)  # writes the new state, revision 0
    new_path = state_path_for(setup)
    new_path.unlink()
    legacy = setup.with_name("bed.toml.state.json")
    first = SetupStore(setup, state_dir=tmp_path / "s1")
    legacy.write_text(json.dumps({"revision": 7, "sha256": first.sha256, "origin": "push", "last_device_session": 5}))
    store = SetupStore(setup, state_dir=tmp_path / "s2")
    assert store.revision == 7 and store.origin == "push" and store.state_path.parent == tmp_path / "s2"
