"""The console scripts' preparation: search path order, user entries, defaults, missing devkit."""

from __future__ import annotations

import pytest

from polaris_planner.nuplan.script import launcher
from polaris_planner.nuplan.script.launcher import DEVKIT_SEARCH_PATH, NUBOARD, SIMULATION, build_overrides


def _search_path(overrides):
    (entry,) = [arg for arg in overrides if arg.startswith("hydra.searchpath=")]
    return entry[len("hydra.searchpath=[") : -1].split(",")


def test_ours_first_then_the_devkit_entries_are_re_added():
    overrides = build_overrides(["planner=idm_planner"], SIMULATION, with_tuplan=False)
    path = _search_path(overrides)
    assert path[0] == launcher.our_search_path()
    assert path[1:] == list(DEVKIT_SEARCH_PATH)
    assert overrides[0] == "planner=idm_planner"


def test_user_search_path_is_merged_not_replacing():
    user = "hydra.searchpath=[pkg://my_plugin.config, 'file:///tmp/cfg']"
    path = _search_path(build_overrides([user], SIMULATION, with_tuplan=True))
    assert path[1:3] == ["pkg://my_plugin.config", "file:///tmp/cfg"]
    assert path[3:5] == list(DEVKIT_SEARCH_PATH)
    assert "pkg://tuplan_garage.planning.script.config.simulation" in path
    assert len(path) == len(set(path))


def test_nuboard_defaults_to_our_builder_unless_given():
    assert "scenario_builder=polaris_synthetic" in build_overrides([], NUBOARD, with_tuplan=False)
    overrides = build_overrides(["scenario_builder=nuplan"], NUBOARD, with_tuplan=False)
    assert "scenario_builder=polaris_synthetic" not in overrides
    assert "scenario_builder=polaris_synthetic" not in build_overrides([], SIMULATION, with_tuplan=False)


def test_nuboard_gets_its_server_settings_group_once():
    assert build_overrides([], NUBOARD, with_tuplan=False).count("+nuboard_server=default") == 1
    assert build_overrides(["+nuboard_server=default"], NUBOARD, with_tuplan=False).count("+nuboard_server=default") == 1
    assert not any("nuboard_server" in arg for arg in build_overrides([], SIMULATION, with_tuplan=False))


def test_environment_defaults_only_fill_gaps():
    environ = {"NUPLAN_EXP_ROOT": "/somewhere"}
    applied = launcher.apply_environment_defaults(environ)
    assert environ["NUPLAN_EXP_ROOT"] == "/somewhere" and "NUPLAN_EXP_ROOT" not in applied
    assert environ["NUPLAN_SIMULATION_ALLOW_ANY_BUILDER"] == "1"
    assert {"NUPLAN_DATA_ROOT", "NUPLAN_MAPS_ROOT"} <= set(applied)


def test_missing_devkit_gives_a_clear_message(monkeypatch, capsys):
    monkeypatch.setattr(launcher, "devkit_available", lambda: False)
    assert launcher.launch(SIMULATION, [], "nuplan_run_simulation") == 2
    message = capsys.readouterr().err
    assert "nuplan-devkit is not installed" in message and "polaris-planner[nuplan]" in message


def test_installed_configs_are_found_as_a_package():
    assert launcher.our_search_path() == launcher.OUR_SEARCH_PATH  # the suite runs on an (editable) install


def test_checkout_config_is_found_without_an_install(monkeypatch):
    real_find_spec = launcher.importlib.util.find_spec
    monkeypatch.setattr(launcher.importlib.util, "find_spec",
                        lambda name, *args: None if name == "polaris_planner.config" else real_find_spec(name, *args))
    assert launcher.our_search_path() == f"file://{launcher.CHECKOUT_CONFIG}"
    assert (launcher.CHECKOUT_CONFIG / "planner" / "polaris_planner.yaml").is_file()


def test_neither_an_install_nor_a_checkout_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setattr(launcher.importlib.util, "find_spec", lambda name, *args: None)
    monkeypatch.setattr(launcher, "CHECKOUT_CONFIG", tmp_path / "config")
    with pytest.raises(FileNotFoundError, match="polaris_planner.config is not installed"):
        launcher.our_search_path()


@pytest.mark.parametrize("value,expected", [("[a,b]", ["a", "b"]), ("'[a, b]'", ["a", "b"]), ("a", ["a"])])
def test_search_path_values_parse(value, expected):
    assert launcher._parse_search_path(value) == expected


def test_script_path_keeps_the_console_script_so_ddp_can_rerun_it(monkeypatch, tmp_path):
    script = tmp_path / "nuplan_run_training"
    script.write_text("#!/usr/bin/env python\n")
    monkeypatch.setattr(launcher.sys, "argv", [str(script), "py_func=train"])
    assert launcher.script_path("nuplan_run_training") == str(script)
    monkeypatch.setattr(launcher.sys, "argv", ["-c"])
    assert launcher.script_path("nuplan_run_training") == "nuplan_run_training"


def test_closed_loop_on_our_builder_gets_the_scenario_vehicle_controller():
    ours = ["+simulation=closed_loop_reactive_agents", "scenario_builder=polaris_synthetic"]
    assert "ego_controller=polaris_two_stage_controller" in build_overrides(ours, SIMULATION, with_tuplan=False)
    chosen = build_overrides([*ours, "ego_controller=perfect_tracking_controller"], SIMULATION, with_tuplan=False)
    assert "ego_controller=polaris_two_stage_controller" not in chosen
    for other in (["+simulation=open_loop_boxes", "scenario_builder=polaris_synthetic"],
                  ["+simulation=closed_loop_reactive_agents", "scenario_builder=nuplan"]):
        assert not any(arg.startswith("ego_controller=") for arg in build_overrides(other, SIMULATION, with_tuplan=False))
