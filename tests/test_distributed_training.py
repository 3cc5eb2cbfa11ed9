"""Data-parallel training under torchrun (gloo, two ranks on this CPU): the same step as one
process on the union of the ranks' samples, ranks that stay identical, a resume that loses
nothing, and a one-process torchrun that is a plain run.

Run as a script by torchrun (``python -m torch.distributed.run … tests/test_distributed_training.py
OUT``), this file is also the workers' program: :func:`rank_worker` trains one rank and saves
what the tests compare.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from filters.training import Trainer, default_config, main
from filters.training.checkpoint import read_checkpoint
from filters.training.distributed import Replicas, join_process_group, rank_seed
from filters.training.loss import hji_residual, residual_loss
from filters.training.sampling import rank_share

REPO = Path(__file__).resolve().parent.parent
# the shipped Air3D recipe (residual focus on: focus_fraction 0.5) at a test's size
OPTIONS = {"steps": 6, "batch_size": 256, "hidden_width": 16, "hidden_layers": 2, "threads": 1}
CLI_OPTIONS = [item for name, value in OPTIONS.items() for item in (f"--{name.replace('_', '-')}", str(value))]
STOP_AT = 3  # the interrupted run's checkpoint


def tiny_config():
    return default_config("air3d", checkpoint_minutes=60, **OPTIONS)


def torchrun(ranks, *arguments, cwd):
    """Run ``arguments`` (a script and its options) under torchrun on ``ranks`` CPU processes."""
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={ranks}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy"}
    done = subprocess.run(
        [*command, *map(str, arguments)], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done


def rank_worker(out: Path) -> None:
    """One rank: an uninterrupted run, and a run stopped after STOP_AT steps (with its first
    batch, averaged gradients, focus points and weights saved), then a non-finite loss on rank 1 only."""
    config = tiny_config()
    replicas = join_process_group("cpu")
    rank = replicas.rank

    def run_dir(name):  # rank 0's is the run's; the others' must stay unwritten
        return out / (name if rank == 0 else f"{name}_rank{rank}")

    Trainer(config, run_dir("straight"), replicas).train(progress=False)

    trainer = Trainer(config, run_dir("stopped"), replicas)
    before = trainer.generator.get_state()
    first_batch = trainer.sample_batch(0)
    trainer.generator.set_state(before)
    initial = {name: tensor.clone() for name, tensor in trainer.network.state_dict().items()}
    trainer.train_step()
    record = {
        "batch": first_batch,
        "initial": initial,
        "gradients": [p.grad.clone() for p in trainer.network.parameters()],
        "focus": [t.clone() for t in trainer._focus],
    }
    while trainer.step < STOP_AT:
        trainer.train_step()
    trainer.save_checkpoint()
    record["weights"] = {name: tensor.clone() for name, tensor in trainer.network.state_dict().items()}

    if rank == 1:  # a NaN in one rank's loss only: every rank must stop, none may step
        original = trainer.system.target
        trainer.system.target = lambda state, params: original(state, params) * float("nan")
    try:
        trainer.train_step()
        record["stopped_on_nan"] = False
    except FloatingPointError:
        record["stopped_on_nan"] = True
    record["weights_after_nan"] = {name: tensor.clone() for name, tensor in trainer.network.state_dict().items()}
    torch.save(record, out / f"rank{rank}.pt")
    replicas.close(together=True)


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    """The two ranks' records, and their run folders, from one torchrun of :func:`rank_worker`."""
    out = tmp_path_factory.mktemp("two_ranks")
    torchrun(2, Path(__file__), out, cwd=out)
    return out, [torch.load(out / f"rank{rank}.pt", weights_only=True) for rank in (0, 1)]


def test_the_first_step_is_one_process_step_on_the_union_of_the_ranks_samples(two_ranks):
    """Both ranks start from the same weights and hold the same averaged gradients, which are one
    process's gradients on the two batches together; the focus points are the union's worst."""
    _, records = two_ranks
    batches = [record["batch"] for record in records]
    assert all(len(batch[0]) == 128 for batch in batches)  # each rank its half of the global 256
    assert not torch.equal(batches[0][0], batches[1][0])  # from streams of their own
    for name, tensor in records[0]["initial"].items():
        assert torch.equal(records[1]["initial"][name], tensor)
    for mine, theirs in zip(records[0]["gradients"], records[1]["gradients"], strict=True):
        assert torch.equal(mine, theirs)

    single = Trainer(tiny_config(), "unused")
    single.network.load_state_dict(records[0]["initial"])
    state, tau, params = (torch.cat([batches[0][i], batches[1][i]]) for i in range(3))
    residual, _ = hji_residual(single.network, state, tau, params)
    residual_loss(residual, single.config.loss).backward()
    for averaged, parameter in zip(records[0]["gradients"], single.network.parameters(), strict=True):
        torch.testing.assert_close(averaged, parameter.grad, rtol=1e-5, atol=1e-7)

    worst = torch.topk(residual.detach().abs(), 128).indices
    expected = torch.cat([state.detach()[worst], tau.detach()[worst, None], params[worst]], 1)
    for record in records:
        chosen = torch.cat([record["focus"][0], record["focus"][1][:, None], record["focus"][2]], 1)
        assert torch.equal(chosen[chosen[:, 3].argsort()], expected[expected[:, 3].argsort()])


def test_the_ranks_weights_stay_identical_and_a_nan_on_one_rank_stops_both(two_ranks):
    _, records = two_ranks
    for name, tensor in records[0]["weights"].items():
        assert torch.equal(records[1]["weights"][name], tensor), name
        assert not torch.equal(records[0]["initial"][name], tensor), f"{name} did not train"
    for record in records:
        assert record["stopped_on_nan"]
        for name, tensor in record["weights"].items():
            assert torch.equal(record["weights_after_nan"][name], tensor)


def test_only_rank_0_writes_and_the_checkpoint_holds_every_ranks_sampler(two_ranks):
    out, _ = two_ranks
    assert not (out / "straight_rank1").exists() and not (out / "stopped_rank1").exists()
    payload = read_checkpoint(out / "stopped" / "checkpoint.pt")
    assert payload["world_size"] == 2 and payload["step"] == STOP_AT
    first, second = payload["rank_generators"]
    assert not torch.equal(first, second)
    log = (out / "straight" / "losses.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in log] == ["step", "6"]  # one writer: the header and the end once


def test_a_stopped_two_rank_run_resumes_to_the_uninterrupted_runs_weights(two_ranks, monkeypatch, capsys):
    """Resumed by torchrun train_filter.py --resume in fresh processes: the weights equal the
    uninterrupted run's bit for bit. Another world size is refused, naming the ranks needed."""
    out, _ = two_ranks
    monkeypatch.chdir(out)
    plain = ["air3d", "--resume", "--run-dir", str(out / "stopped"), "--out", str(out / "plain"), "--no-progress"]
    with pytest.raises(SystemExit) as refused:
        main(plain)
    assert refused.value.code == 2
    message = capsys.readouterr().err
    assert "2 rank(s)" in message and "--nproc_per_node=2" in message
    assert read_checkpoint(out / "stopped" / "checkpoint.pt")["step"] == STOP_AT

    done = torchrun(
        2, REPO / "train_filter.py", "air3d", "--resume", "--run-dir", out / "stopped", "--no-progress", cwd=out
    )
    assert f"resumed {out / 'stopped'} at step {STOP_AT}/6" in done.stdout
    assert done.stdout.count("trained air3d: 6 steps on 2 ranks") == 1  # rank 0 alone reports
    straight = read_checkpoint(out / "straight" / "checkpoint.pt")
    resumed = read_checkpoint(out / "stopped" / "checkpoint.pt")
    assert resumed["step"] == straight["step"] == 6
    for name, tensor in straight["model"].items():
        assert torch.equal(resumed["model"][name], tensor), name
    for saved, again in zip(straight["rank_generators"], resumed["rank_generators"], strict=True):
        assert torch.equal(saved, again)


def test_one_process_under_torchrun_is_a_plain_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    common = ["air3d", *CLI_OPTIONS, "--no-progress"]
    assert main([*common, "--run-dir", str(tmp_path / "plain")]) == 0
    torchrun(1, REPO / "train_filter.py", *common, "--run-dir", tmp_path / "torchrun", cwd=tmp_path)
    expected = load_file(tmp_path / "plain" / "model" / "model.safetensors")
    actual = load_file(tmp_path / "torchrun" / "model" / "model.safetensors")
    assert expected.keys() == actual.keys()
    for name, tensor in expected.items():
        assert torch.equal(actual[name], tensor), name


def test_the_ranks_shares_split_the_batch_and_their_seeds_differ():
    for count, world in ((256, 2), (257, 2), (10, 3), (5, 5), (128, 1)):
        shares = [rank_share(count, rank, world) for rank in range(world)]
        assert [i for share in shares for i in range(count)[share]] == list(range(count))
        assert max(s.stop - s.start for s in shares) - min(s.stop - s.start for s in shares) <= 1
    assert rank_seed(7, 0, 1) == 7  # a world of one draws what a plain run draws
    seeds = {rank_seed(seed, rank, 2) for seed in (0, 1, -1) for rank in (0, 1)}
    assert len(seeds) == 6 and rank_seed(0, 1, 2) == rank_seed(0, 1, 2)


def test_a_plain_run_needs_no_process_group_and_reads_checkpoints_from_before_ranks(tmp_path, monkeypatch):
    """Outside torchrun (or with WORLD_SIZE=1) there is no process group and no collective; a
    checkpoint without a world size (written before data-parallel training) is a world of one."""
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert join_process_group("cpu") == Replicas()
    trainer = Trainer(tiny_config(), tmp_path)
    trainer.train_step()
    trainer.save_checkpoint()
    payload = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert payload["world_size"] == 1 and torch.equal(payload["rank_generators"][0], payload["generator"])
    del payload["world_size"], payload["rank_generators"]
    torch.save(payload, tmp_path / "checkpoint.pt")
    resumed = Trainer(tiny_config(), tmp_path)
    resumed.load_checkpoint()
    trainer.train_step()
    resumed.train_step()
    for name, tensor in trainer.network.state_dict().items():
        assert torch.equal(resumed.network.state_dict()[name], tensor)


if __name__ == "__main__":
    rank_worker(Path(sys.argv[1]))
