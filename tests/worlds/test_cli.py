"""`polaris-planner generate` writes loadable, checked scenario files named by stream index, type and token."""

import json

import numpy as np
import pytest

from polaris_planner.cli import main
from polaris_planner.scene import load_scenario
from polaris_planner.worlds import cli as generate_cli
from polaris_planner.worlds.generator import GenerationError, generate_scenario, scenario_jobs


def test_generate_two_scenarios_with_two_workers(tmp_path, capsys):
    out = tmp_path / "worlds"
    code = main(["generate", "--out", str(out), "--num", "2", "--seed", "7", "--workers", "2", "--json",
                 "--types", "high_lateral_acceleration", "low_magnitude_speed"])
    assert code == 0
    files = sorted(out.glob("*.polaris.npz"))
    assert [f.name.split("-")[1] for f in files] == ["high_lateral_acceleration", "low_magnitude_speed"]
    for path, (scenario_type, seed) in zip(files, scenario_jobs(2, 7, ["high_lateral_acceleration", "low_magnitude_speed"])):
        scenario = load_scenario(path)
        assert path.name.endswith(f"{scenario.metadata.token}.polaris.npz")
        expected = generate_scenario(scenario_type, seed)  # each file holds its stream position's scenario
        assert scenario.metadata == expected.metadata and np.array_equal(scenario.ego.pose, expected.ego.pose)
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["scenarios"] == 2 and report["workers"] == 2
    assert report["rate"] == pytest.approx(2 / report["seconds"]) and report["rate_per_worker"] == pytest.approx(report["rate"] / 2)


def test_generate_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit):
        main(["generate", "--out", str(tmp_path), "--num", "0"])
    with pytest.raises(SystemExit):
        main(["generate", "--out", str(tmp_path), "--num", "1", "--types", "parking"])


def test_a_failing_scenario_is_reported_and_the_rest_written_then_skip_existing_finishes(tmp_path, monkeypatch, caplog,
                                                                                        capsys):
    def flaky(scenario_type, seed, config=None):
        if scenario_type == "low_magnitude_speed":
            raise GenerationError("no valid scenario (simulated)")
        return generate_scenario(scenario_type, seed, config)

    out = tmp_path / "worlds"
    args = ["generate", "--out", str(out), "--num", "3", "--seed", "3", "--types", "high_lateral_acceleration",
            "low_magnitude_speed"]
    monkeypatch.setattr(generate_cli, "generate_scenario", flaky)
    assert main(args + ["--json"]) == 1
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["scenarios"] == 2 and report["failed"] == 1 and "low_magnitude_speed" in report["failures"][0]
    assert [f.name[:6] for f in sorted(out.glob("*.polaris.npz"))] == ["000000", "000002"]
    assert "scenario 1 of the stream (low_magnitude_speed" in caplog.text and "--skip-existing" in caplog.text

    kept = {f.name: f.stat().st_mtime_ns for f in out.glob("*.polaris.npz")}
    calls = []
    monkeypatch.setattr(generate_cli, "generate_scenario", lambda *a, **k: calls.append(a) or generate_scenario(*a, **k))
    assert main(args + ["--skip-existing"]) == 0
    assert [a[0] for a in calls] == ["low_magnitude_speed"]
    files = sorted(out.glob("*.polaris.npz"))
    assert [f.name[:6] for f in files] == ["000000", "000001", "000002"]
    assert all(kept[f.name] == f.stat().st_mtime_ns for f in files if f.name in kept)
    capsys.readouterr()
    assert main(args + ["--skip-existing", "--json"]) == 0 and len(calls) == 1
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report == {"scenarios": 0, "failed": 0, "failures": [], "already_present": 3}
