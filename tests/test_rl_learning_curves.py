"""The RL learning-curve benchmark's own logic: the plan, the curve read from SB3's CSV, the
aggregation over seeds, the resume-skip, the pooled tables and the model under no filter (no training)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks import rl_learning_curves as curves


def test_every_sac_scenario_has_its_envs_and_a_bad_count_is_refused(capsys):
    assert set(curves.SAC_N_ENVS) == set(curves.SAC_SCENARIOS)
    assert curves.SAC_N_ENVS["air3d"] == 2  # one gradient step per 2 env steps
    with pytest.raises(SystemExit):
        curves.main(["--sac-n-envs", "0", "--report-only"])
    assert "--sac-n-envs" in capsys.readouterr().err


def test_plan_runs_whole_seeds_of_every_setting_in_turn():
    runs = curves.plan(3)
    per_seed = 3 * (len(curves.PPO_SCENARIOS) + len(curves.SAC_SCENARIOS))
    assert len(runs) == 3 * per_seed == len({r.name for r in runs})
    ppo = [r for r in runs if r.algo == "ppo"]
    assert runs[: len(ppo)] == ppo  # every PPO run before the first SAC run
    assert [r.seed for r in ppo] == sorted(r.seed for r in ppo)  # seed 0 finishes before seed 1 starts
    assert {(r.scenario, r.algo) for r in runs if r.algo == "sac"} == {(s, "sac") for s in curves.SAC_SCENARIOS}
    assert curves.evaluation_modes("none") == ("none", "nominal", "adaptive")
    assert curves.evaluation_modes("adaptive") == ("none", "adaptive")


def test_read_curve_keeps_missing_values_as_nan(tmp_path: Path):
    csv = tmp_path / "progress.csv"
    csv.write_text(
        "time/total_timesteps,rollout/ep_rew_mean,safety/episode_cost,safety/episodes_total\n"
        "4096,-1.5,,3\n8192,2.0,0.25,7\n"
    )
    curve = curves.read_curve(csv)
    assert curve["steps"] == [4096.0, 8192.0]
    assert curve["return"] == [-1.5, 2.0]
    assert math.isnan(curve["cost"][0]) and curve["cost"][1] == 0.25
    assert all(math.isnan(v) for v in curve["safe_start_failures"])  # a column the log lacks
    assert curves.read_curve(tmp_path / "absent.csv")["steps"] == []


def test_aggregate_interpolates_seeds_onto_the_steps_they_all_cover():
    a = {"steps": [0, 10, 20, 30], "return": [0.0, 1.0, 2.0, 3.0]}  # return = steps / 10
    b = {"steps": [5, 15, 25], "return": [1.5, math.nan, 5.5]}  # return = steps / 5 + 0.5, one gap
    agg = curves.aggregate([a, b], "return", points=5)
    assert agg["seeds"] == 2
    np.testing.assert_allclose(agg["steps"], np.linspace(5, 25, 5))
    expected = np.stack([agg["steps"] / 10, agg["steps"] / 5 + 0.5])
    np.testing.assert_allclose(agg["mean"], expected.mean(axis=0))
    np.testing.assert_allclose(agg["low"], expected.min(axis=0))
    np.testing.assert_allclose(agg["high"], expected.max(axis=0))
    assert curves.aggregate([{"steps": [1], "return": [2.0]}], "return")["seeds"] == 0  # one point is no curve


def test_a_finished_run_is_not_run_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    run = curves.Run("air3d", "ppo", "adaptive", 2)
    path = curves.result_path(tmp_path, run)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"run": run.__dict__, "marker": 7}))

    def no_training(*args, **kwargs):
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(curves, "train", no_training)
    assert curves.run_one(run, 100, tmp_path, 5, 2, 4)["marker"] == 7


def _result(mode: str, seed: int, safe: int, safe_failures: int, returns: dict[str, float]) -> dict:
    evaluation = {
        m: {
            "episodes": 10,
            "success_rate": 0.5,
            "safe_start_episodes": 8,
            "safe_start_failure_rate": 0.25,
            "mean_return": r,
        }
        for m, r in returns.items()
    }
    summary = {
        "safe_start_episodes": safe,
        "failures_from_safe_starts": safe_failures,
        "successes_during_training": 1,
        "episodes": safe + 2,
    }
    run = {"scenario": "air3d", "algo": "ppo", "mode": mode, "seed": seed}
    return {"run": run, "summary": summary, "evaluation": evaluation, "curve": {}, "window": 16}


def test_tables_pool_seeds_and_compare_with_the_unfiltered_agent_under_the_same_filter():
    results = [
        _result("adaptive", 1, 20, 0, {"none": 1.0, "adaptive": 5.0}),
        _result("none", 0, 30, 6, {"none": 2.0, "nominal": 3.0, "adaptive": 4.0}),
        _result("adaptive", 0, 10, 1, {"none": 0.0, "adaptive": 3.0}),
    ]
    training = curves.training_table(results)
    assert len(training) == 4 and training[2].startswith("| air3d | PPO | none |")  # modes in order
    adaptive = training[3].split(" | ")
    assert adaptive[3:5] == ["2", "34"]  # seeds, training episodes pooled
    assert adaptive[5].startswith("1 of 30 (3.3 %")  # training failures from safe starts, pooled
    evaluation = curves.evaluation_table(results)[3].split(" | ")
    assert evaluation[3].startswith("4.00 (3.00 to 5.00)")  # under its own filter, mean over seeds
    assert evaluation[4].startswith("4.00 (4.00 to 4.00)")  # the unfiltered agent under adaptive
    assert evaluation[5].startswith("10 of 20 (50.0 %")  # success under its filter, pooled
    assert evaluation[6].startswith("4 of 16 (25.0 %")  # evaluation failures from safe starts, pooled


def test_an_explicit_model_counts_safe_starts_under_no_filter(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from filters.rl import train_agent
    from filters.rl.env_factories import make_vector_env

    seen = []

    def envs_then_stop(scenario, filter_mode, vf, *args):
        seen.append(vf)
        raise StopIteration  # the envs are what this test checks: no training

    monkeypatch.setattr(train_agent, "_training_envs", envs_then_stop)
    for model in ("human_robot", None):
        with pytest.raises(StopIteration):
            curves.train("human_robot", "ppo", "none", 64, tmp_path / str(model), model=model, progress=False)
    loaded, absent = seen
    assert loaded is not None and absent is None  # unfiltered, without a worst-case opponent: no model unless named
    env = make_vector_env("human_robot", "none", loaded, 2)
    env.seed(0)
    env.reset()
    stats = env.venv.env  # VecMonitor → VectorEnvAdapter → VectorSafetyEpisodeStats
    assert stats.value_function is loaded and stats.started_safe.all()  # every human–robot start is safe
    env.close()


def test_part_of_the_plan_on_v1_runs_under_its_own_names_and_the_v1_defaults():
    runs = curves.plan(2, ("air3d", "three_vehicle"), (), ("adaptive",), "v1")
    assert [r.name for r in runs] == [
        "air3d_ppo_adaptive_s0_v1",
        "three_vehicle_ppo_adaptive_s0_v1",
        "air3d_ppo_adaptive_s1_v1",
        "three_vehicle_ppo_adaptive_s1_v1",
    ]
    assert runs[1].env_overrides()["start_clearance"] == 0.1  # -v1's registered defaults
    assert curves.Run("air3d", "ppo", "adaptive", 0).env_overrides() == {}  # v0: the scenario's env as it is
    assert curves.Run("air3d", "ppo", "adaptive", 0).name == "air3d_ppo_adaptive_s0"  # the old names stand


def test_the_training_table_counts_failures_from_recoverable_safe_starts():
    old = _result("adaptive", 0, 10, 1, {"none": 0.0, "adaptive": 3.0})  # written before the count existed
    counted = [_result("adaptive", seed, 40, 2, {"none": 0.0, "adaptive": 3.0}) for seed in (0, 1)]
    for result, (starts, failures) in zip(counted, ((38, 0), (37, 1)), strict=True):
        result["summary"].update(recoverable_safe_starts=starts, failures_from_recoverable_starts=failures)
    counted[1]["run"]["version"] = "v1"
    lines = curves.training_table([old, *counted])
    v0_line, v1_line = lines[2].split(" | "), lines[3].split(" | ")
    # one v0 result lacks the count: its group shows a dash; -v1's results form a group of their own
    assert lines[2].startswith("| air3d | PPO | adaptive |") and v0_line[6] == "–"
    assert lines[3].startswith("| air3d (-v1) | PPO | adaptive |")
    assert v1_line[5].startswith("2 of 40 (5.0 %") and v1_line[6].startswith("1 of 37 (2.7 %")
    alone = curves.training_table(counted[:1])[2].split(" | ")
    assert alone[6].startswith("0 of 38 (0.0 %")


def test_a_penalised_run_is_named_apart_and_compared_with_the_unpenalised_unfiltered_agent():
    """An intervention penalty goes into the filtered runs' names and table labels only; the
    unfiltered agent (which no filter overrides) is the same run, found as the penalised group's baseline."""
    runs = curves.plan(1, ppo=("air3d",), sac=(), modes=("none", "adaptive"), version="v1", intervention_penalty=0.05)
    assert [run.name for run in runs] == ["air3d_ppo_none_s0_v1", "air3d_ppo_adaptive_s0_v1_penalty0.05"]
    penalised = _result("adaptive", 0, 10, 0, {"none": 0.0, "adaptive": 6.0})
    penalised["run"] |= {"version": "v1", "intervention_penalty": 0.05}
    unfiltered = _result("none", 0, 10, 5, {"none": 1.0, "adaptive": 7.0})
    unfiltered["run"] |= {"version": "v1", "intervention_penalty": 0.0}
    rows = curves.evaluation_table([penalised, unfiltered])
    row = next(line for line in rows if "penalty 0.05" in line).split(" | ")
    assert row[0] == "| air3d (-v1, penalty 0.05)" and row[3].startswith("6.00") and row[4].startswith("7.00")


def test_a_penalised_run_is_drawn_in_the_figure_of_its_scenario_under_a_plain_file_name(tmp_path: Path):
    curve = {"steps": [0.0, 100.0], "return": [1.0, 2.0], "cost": [0.0, 0.0], "safe_start_failures": [0.0, 0.0]}
    penalised = _result("adaptive", 0, 10, 0, {"none": 0.0, "adaptive": 6.0})
    penalised["run"] |= {"version": "v1", "intervention_penalty": 0.2}
    unfiltered = _result("none", 0, 10, 5, {"none": 1.0, "adaptive": 7.0})
    unfiltered["run"] |= {"version": "v1", "intervention_penalty": 0.0}
    for result in (penalised, unfiltered):
        result["curve"] = curve
    written = curves.plot([penalised, unfiltered], tmp_path)
    assert [path.name for path in written] == ["rl_curves_air3d_v1_ppo.png"]
    assert written[0].stat().st_size > 0
