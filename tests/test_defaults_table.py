"""The defaults table: one README line per shipped scenario from its evaluation's summaries."""

import pytest

from filters.assurance.defaults_table import defaults_row, main
from filters.assurance.statistics import wilson_interval


def _summary(safe: int, rate: float, success: float = 0.5) -> dict[str, float]:
    return {
        "episodes": 200,
        "safe_start_episodes": safe,
        "safe_start_failure_rate": rate,
        "success_rate": success,
        "override_fraction": 0.059,
        "no_safe_action_episode_rate": 0.01,
    }


def test_a_row_gives_counts_rates_and_wilson_intervals_of_the_safe_starts():
    summaries = {"none": _summary(191, 45 / 191), "nominal": _summary(191, 4 / 191), "adaptive": _summary(191, 0.0)}
    row = defaults_row("air3d", summaries)
    low, high = wilson_interval(45, 191)
    assert row.startswith("| air3d (collision) | 191 of 200 | 45 (23.6 %, ")
    assert f"45 (23.6 %, {100 * low:.1f}–{100 * high:.1f})" in row
    assert "| 0 (0.0 %, 0.0–2.0) |" in row
    assert row.endswith("| 50.0 / 50.0 % | 5.9 % | 1.0 % |")


def test_a_scenario_without_safe_starts_shows_a_dash():
    summaries = {mode: _summary(0, 0.0) for mode in ("none", "nominal", "adaptive")}
    assert "| 0 of 200 | – | – | – |" in defaults_row("rocket_landing", summaries)


def test_no_episodes_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(["--episodes", "0"])
    assert "--episodes must be at least 1" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "expected_id"), [([], "ParamRocketLanding-v1"), (["--version", "v0"], "ParamRocketLanding-v0")]
)
def test_the_table_runs_the_v1_defaults_unless_told_v0(argv, expected_id, monkeypatch, capsys):
    import safe_envs
    from filters.assurance import defaults_table

    calls = []

    def fake_evaluate(scenario, episodes, seed, progress, env_overrides):
        calls.append((scenario, env_overrides))
        return {mode: _summary(2, 0.5) for mode in ("none", "nominal", "adaptive")}, []

    monkeypatch.setattr(defaults_table, "evaluate", fake_evaluate)
    main(["--episodes", "2", "--scenarios", "rocket_landing", *argv])
    spec = safe_envs.get_scenario("rocket_landing")
    assert calls == [("rocket_landing", spec.version_overrides(expected_id))]
    assert bool(calls[0][1]) == expected_id.endswith("-v1")
    assert f"the defaults of {expected_id}" in capsys.readouterr().out
