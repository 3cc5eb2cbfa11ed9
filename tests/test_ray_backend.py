"""The Ray backend gives the serial answers: the falsifier's arrays, a certificate's counts, an
evaluation's episodes, also when a worker dies mid-chunk (filters.assurance.backend)."""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.backend import ModelFiles
from filters.assurance.certificates import certify_closed_loop
from filters.assurance.evaluate import evaluate
from filters.assurance.falsify import falsify
from filters.assurance.rollouts import random_policy
from filters.assurance.sampling import sample_accepted
from filters.guard.convention import default_threshold

ray = pytest.importorskip("ray")

torch.set_num_threads(1)

LOOP = {"horizon_s": 0.5, "dt": 0.01, "samples": 4, "rounds": 2, "segments": 4, "seed": 5}


def _certified_starts(vf, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    return sample_accepted(vf, count, default_threshold(vf), np.random.default_rng(seed), as_filtered=True)


def _assert_same_result(ray_result, serial_result) -> None:
    """Every field equal, arrays bit for bit (the wall-clock aside)."""
    for field in dataclasses.fields(serial_result):
        mine, theirs = getattr(ray_result, field.name), getattr(serial_result, field.name)
        if field.name == "seconds":
            continue
        if isinstance(theirs, np.ndarray):
            assert mine.dtype == theirs.dtype and np.array_equal(mine, theirs, equal_nan=True), field.name
        else:
            assert mine == theirs, field.name


def test_the_falsifier_on_ray_equals_the_serial_run(air3d, cluster):
    starts, params = _certified_starts(air3d, 36)
    # 40 rows = 10 starts a chunk: chunks of 10, 10, 10 and 6 starts
    serial = falsify(air3d, starts, params, policy="random", chunk_rows=40, **LOOP)
    on_ray = falsify(air3d, starts, params, policy="random", chunk_rows=40, backend=cluster, **LOOP)
    _assert_same_result(on_ray, serial)
    assert on_ray.count == 36 and on_ray.disturbances.shape == (36, 50, 1)


def test_a_closed_loop_certificate_on_ray_has_the_serial_counts_and_epsilon(cluster):
    """The rocket over a 0.5 s episode (shorter than T: some certified starts miss the pad) gives
    violations to add up; 28 rows = 7 starts a chunk, so N = 45 falls into uneven chunks."""
    rocket = load_value_function("rocket_landing")
    settings = {"epsilon": 0.05, "confidence": 0.1, "samples": 4, "rounds": 1, "segments": 2}
    settings |= {"dt": 0.1, "horizon_s": 0.5, "chunk_rows": 28}
    serial = certify_closed_loop(rocket, **settings)
    on_ray = certify_closed_loop(rocket, backend=cluster, **settings)
    assert serial["samples"] == 45 and 45 % 7 != 0 and serial["violations"] > 0
    for key in ("samples", "violations", "epsilon", "worst_outcome", "level", "adversary"):
        assert on_ray[key] == serial[key], key


def test_an_evaluation_on_ray_has_the_serial_episodes(air3d, cluster):
    """Random actions keyed by each batch's seeds; 8 episodes in batches of 3 (3, 3, 2) per mode."""
    common = {"batch_size": 3, "modes": ("none", "adaptive"), "progress": False, "env_overrides": {"max_time": 0.6}}
    serial_summary, serial_episodes = evaluate("air3d", 8, air3d, policy=random_policy(0), **common)
    ray_summary, ray_episodes = evaluate("air3d", 8, air3d, policy=random_policy(0), backend=cluster, **common)
    assert ray_episodes == serial_episodes
    assert ray_summary == serial_summary
    assert serial_summary["none"]["episodes"] == 8 and serial_summary["none"]["failure_rate"] > 0


def test_a_worker_refuses_model_files_whose_weights_do_not_match_the_drivers_hash(air3d):
    files = ModelFiles.of(air3d)
    assert files.weights_sha256 == hashlib.sha256(files.weights).hexdigest()
    loaded = files.load()
    assert loaded.directory is None and loaded.options == air3d.options
    states = np.random.default_rng(0).uniform(air3d.system.state_low, air3d.system.state_high, (64, 3))
    assert np.array_equal(loaded.value(states, [0.5]), air3d.value(states, [0.5]))
    damaged = dataclasses.replace(files, weights=files.weights[:-1] + bytes([files.weights[-1] ^ 1]))
    with pytest.raises(ValueError, match="not the driver's"):
        damaged.load()


@dataclasses.dataclass(frozen=True)
class DiesOnFirstAttempt:
    """A fixed policy whose worker process dies (``os._exit``) the first time it meets each chunk.
    A chunk is known by its first start state (row 0 at t = 0); a marker file per chunk records
    the attempt. In the driver (the serial run) it never dies."""

    markers: str
    driver_pid: int

    def __call__(self, states: np.ndarray, params: np.ndarray, t: float) -> np.ndarray:
        if t == 0.0 and os.getpid() != self.driver_pid:
            marker = Path(self.markers) / hashlib.sha256(states[0].tobytes()).hexdigest()
            if not marker.exists():
                marker.touch()
                os._exit(1)
        return np.full((len(states), 1), 0.5)


def test_a_chunk_whose_worker_dies_runs_again_with_the_same_starts(air3d, cluster, tmp_path):
    starts, params = _certified_starts(air3d, 24, seed=1)
    policy = DiesOnFirstAttempt(str(tmp_path), os.getpid())
    # 32 rows = 8 starts a chunk: 3 chunks, each of whose first attempts kills its worker
    serial = falsify(air3d, starts, params, policy=policy, chunk_rows=32, **LOOP)
    on_ray = falsify(air3d, starts, params, policy=policy, chunk_rows=32, backend=cluster, **LOOP)
    assert len(list(tmp_path.iterdir())) == 3, "every chunk's first attempt must have died"
    _assert_same_result(on_ray, serial)
