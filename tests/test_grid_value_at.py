"""The grid-point check: hj_reachability's V and the model's at chosen states, on a coarse grid."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("hj_reachability")

from benchmarks import grid_value_at  # noqa: E402


def test_a_touching_pursuer_is_inside_and_a_distant_one_outside_by_both():
    # at 0.3 s to go the gap closes by at most (0.75 + 0.75) · 0.3 = 0.45 m: 0.9·√2 m is out of reach
    states = np.array([[0.0, 0.0, 0.0], [0.9, 0.9, 0.0]])
    grid, model, spacing = grid_value_at.grid_and_model_values("air3d", np.array([1.0]), states, (21, 21, 11), 0.3)
    assert grid[0] < 0 and model[0] < 0
    assert grid[1] > 0.5 and model[1] > 0.5
    assert spacing[0] == pytest.approx(0.1, abs=1e-6)


def test_a_bad_time_to_go_or_state_is_refused(capsys):
    with pytest.raises(ValueError, match="time_to_go"):
        grid_value_at.grid_and_model_values("air3d", np.array([1.0]), np.zeros((1, 3)), (5, 5, 5), 2.0)
    with pytest.raises(SystemExit):
        grid_value_at.main(["air3d", "--beta", "1", "--state", "0", "0"])
    assert "needs 3 numbers" in capsys.readouterr().err
