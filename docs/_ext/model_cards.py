"""The figures of the model cards, read from the shipped models' ``model.json`` at build time.

Every table comes with the command that reproduces it, derived from what the file records
(sample counts, ε, confidence, horizon, level), so a card cannot drift from its model. The
functions return Markdown; ``param_reach_docs`` renders it and ``tests/test_docs.py`` parses the
commands with the real argument parsers.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from filters.model.shipped_models import shipped_models_dir

SCENARIOS = ("air3d", "human_robot", "rocket_landing", "three_vehicle")
#: the robot closed-loop certificates a model may store: the default crossings, the near starts
ROBOT_CERTIFICATES = ("robot_closed_loop_certification", "robot_closed_loop_certification_near")

#: How each shipped model was trained, stage by stage (the human model is a lineage of eight).
TRAINING_COMMANDS: dict[str, tuple[str, ...]] = {
    "air3d": ("python train_filter.py air3d --threads 2",),
    # time-marched (#47): 0.5 s, then 1 s on it, a round on its own play, a round of the terminal on
    # the falsified closed loops, and the correction refitted on that terminal (trained_models/candidates/README.md)
    "rocket_landing": (
        "python train_filter.py rocket_landing --config recipes/rocket_marching_t05.json --threads 1"
        " --run-dir runs/rocket_t05",
        "python train_filter.py rocket_landing --config recipes/rocket_marching_t10.json"
        " --terminal-model runs/rocket_t05/model --threads 1 --run-dir runs/rocket_t10",
        "python -m filters.assurance.counterexamples rocket_landing --model runs/rocket_t10/model --samples 30000"
        " --seed 777 --dt 0.005 --every 20 --after 0.5"
        " --out trained_models/candidates/rocket_t10_counterexamples/counterexamples.npz",
        "python train_filter.py rocket_landing --config recipes/rocket_marching_counterexamples.json"
        " --terminal-model runs/rocket_t05/model --init-from runs/rocket_t10/model --threads 1"
        " --run-dir runs/rocket_t10_cx",
        "python -m filters.assurance.verify rocket_landing --model runs/rocket_t10_cx/model --samples 20000"
        " --dt 0.005 --certify --calibration-samples 30000 --write",
        "python -m filters.assurance.closed_loop_counterexamples rocket_landing --model runs/rocket_t10_cx/model"
        " --samples 2000 --seed 777 --every 5 --after 0 --below 0.5"
        " --out trained_models/candidates/rocket_t05_closed_loop_counterexamples/counterexamples.npz",
        "python train_filter.py rocket_landing --config recipes/rocket_t05_closed_loop.json"
        " --init-from runs/rocket_t05/model --threads 1 --run-dir runs/rocket_t05_cl",
        "python train_filter.py rocket_landing --config recipes/rocket_marching_closed_loop.json"
        " --terminal-model runs/rocket_t05_cl/model --init-from runs/rocket_t10_cx/model --threads 1"
        " --run-dir runs/rocket_t10_cl",
    ),
    # time-marched: the 1 s terminal (trained_models/three_vehicle/terminal), the next second, one counterexample round
    "three_vehicle": (
        "python train_filter.py three_vehicle --constant tube_horizon=1.0 --threads 1 --run-dir runs/three_vehicle_1s",
        "python train_filter.py three_vehicle --config recipes/three_vehicle_t2_marching.json"
        " --run-dir runs/three_vehicle_t2_marching",
        "python -m filters.assurance.counterexamples three_vehicle --model runs/three_vehicle_t2_marching/model"
        " --samples 100000 --seed 777"
        " --out trained_models/candidates/three_vehicle_t2_counterexamples/counterexamples.npz",
        "python train_filter.py three_vehicle --init-from runs/three_vehicle_t2_marching/model"
        " --config recipes/three_vehicle_t2_counterexamples.json --threads 1"
        " --run-dir runs/three_vehicle_t2_counterexamples",
    ),
    "human_robot": (
        "python train_filter.py human_robot --threads 2",
        "python train_filter.py human_robot --init-from runs/human_robot/model"
        " --config recipes/human_robot_finetune.json --run-dir runs/human_robot_ft",
        "python train_filter.py human_robot --init-from runs/human_robot_ft/model"
        " --config recipes/human_robot_kink_finetune.json --run-dir runs/human_kink_ft",
        "python train_filter.py human_robot --init-from runs/human_kink_ft/model"
        " --config recipes/human_robot_early_tau_stage2.json --run-dir runs/human_early_tau_stage2",
        "python train_filter.py human_robot --init-from runs/human_early_tau_stage2/model"
        " --config recipes/human_robot_early_tau_stage3.json --run-dir runs/human_early_tau_stage3",
        "python train_filter.py human_robot --init-from runs/human_early_tau_stage3/model"
        " --config recipes/human_robot_early_tau_stage4_both.json --run-dir runs/human_early_tau_stage4",
        "python train_filter.py human_robot --init-from runs/human_early_tau_stage4/model"
        " --config recipes/human_robot_widen192.json --run-dir runs/human_widen192",
        "python train_filter.py human_robot --init-from runs/human_widen192/model"
        " --config recipes/human_robot_widen256.json --run-dir runs/human_widen256",
    ),
}

#: The grid-truth commands (they need the ``verify`` extra: hj_reachability and JAX).
GRID_COMMANDS = {
    "air3d": "python -m filters.assurance.grid_agreement air3d --write",
    "human_robot": "python -m filters.assurance.grid_agreement human_robot --grid 501 --write",
}
#: The command that measures and stores the trajectory check's path tolerance.
PATH_TOLERANCE_COMMAND = "python -m filters.assurance.path_tolerance human_robot --write"


def load_metadata(scenario: str) -> dict[str, Any]:
    """The shipped model's ``model.json``."""
    return json.loads((shipped_models_dir() / scenario / "model.json").read_text())


def percent(value: float, digits: int = 2) -> str:
    return f"{100 * value:.{digits}f} %"


def number(value: float) -> str:
    """A short plain form of a flag value: 0.001, 1e-10, 0.2, 4."""
    return f"{value:g}"


def table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table; negative numbers in its cells get a minus sign, not a hyphen."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(re.sub(r"(?<![\w`])-(?=\d)", "−", cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def code_block(commands: list[str] | tuple[str, ...]) -> str:
    return "```bash\n" + "\n".join(commands) + "\n```"


def interval(bounds: list[float]) -> str:
    low, high = bounds
    pi = math.pi
    if math.isclose(low, -pi) and math.isclose(high, pi):
        return "[−π, π)"
    return f"[{low:g}, {high:g}]"


# ----- the commands ------------------------------------------------------------------------
def verify_command(scenario: str, meta: dict[str, Any]) -> str:
    """Rollout validation and the model-adversary certificate, as stored."""
    rollouts = meta["validation"]["rollouts"]
    certificate = meta["certification"]
    parts = [f"python -m filters.assurance.verify {scenario}", f"--samples {rollouts['samples']}"]
    if rollouts["dt"] != 0.005:
        parts.append(f"--dt {number(rollouts['dt'])}")
    parts.append("--certify")
    calibration = certificate.get("calibration_samples")
    if calibration is not None and calibration != 100_000:
        parts.append(f"--calibration-samples {calibration}")
    parts += [
        f"--epsilon {number(_requested_epsilon(certificate))}",
        f"--failure-probability {number(_failure_probability(certificate['confidence']))}",
    ]
    if certificate.get("allowed_violations"):
        parts.append(f"--allowed-violations {certificate['allowed_violations']}")
    return " ".join([*parts, "--write"])


def closed_loop_command(scenario: str, meta: dict[str, Any]) -> str:
    """The closed-loop certificate against the falsifier, as stored."""
    closed = meta["closed_loop_certification"]
    parts = [
        f"python -m filters.assurance.verify {scenario} --adversary falsifier",
        f"--epsilon {number(_requested_epsilon(closed))}",
        f"--failure-probability {number(_failure_probability(closed['confidence']))}",
    ]
    if not math.isclose(closed["horizon_s"], closed_loop_default_horizon(scenario, meta)):
        parts.append(f"--horizon {number(closed['horizon_s'])}")
    segments = int(re.search(r"(\d+) segments", closed["adversary"]).group(1))
    if segments != 8:
        parts.append(f"--segments {segments}")
    if closed["dt"] != 0.01:
        parts.append(f"--dt {number(closed['dt'])}")
    if not math.isclose(closed["level"], meta["certification"]["level"]):
        parts.append(f"--level {number(closed['level'])}")
    if closed.get("allowed_violations"):
        parts.append(f"--allowed-violations {closed['allowed_violations']}")
    return " ".join([*parts, "--write"])


def closed_loop_default_horizon(scenario: str, meta: dict[str, Any]) -> float:
    """The episode length ``verify --adversary falsifier`` certifies without ``--horizon``: the
    scenario's env's, else the model's horizon T."""
    from filters.assurance.verify import episode_length

    length = episode_length(scenario)
    return float(meta["horizon"]) if length is None else length


def _requested_epsilon(certificate: dict[str, Any]) -> float:
    """The ε asked for: the bound that the sample count gives at the allowed violations, just below
    it (the stored ε is the bound of the violations found, which can lie on either side)."""
    from filters.assurance.statistics import binomial_tail_epsilon

    allowed = certificate.get("allowed_violations", 0)
    bound = binomial_tail_epsilon(certificate["samples"], allowed, 1.0 - certificate["confidence"])
    return float(f"{bound:.1g}")


def _failure_probability(confidence: float) -> float:
    """β of "with confidence 1 − β"."""
    return float(f"{1.0 - confidence:.1g}")


def commands(scenario: str) -> list[str]:
    """Every command a model card prints (for the docs tests)."""
    meta = load_metadata(scenario)
    found = [*TRAINING_COMMANDS[scenario], verify_command(scenario, meta), closed_loop_command(scenario, meta)]
    if scenario in GRID_COMMANDS:
        found.append(GRID_COMMANDS[scenario])
    if "path_tolerance" in meta["validation"]:
        found.append(PATH_TOLERANCE_COMMAND)
    found += [robot_closed_loop_command(meta[key]) for key in ROBOT_CERTIFICATES if key in meta]
    return found


# ----- the tables ----------------------------------------------------------------------------
def coverage(scenario: str) -> str:
    """What the model covers: states, β, τ, its network and its training."""
    meta = load_metadata(scenario)
    system = meta["system"]
    network = meta["network"]
    training = meta["training"]
    residual = meta["validation"]["residual"]
    states = zip(system["state_names"], system["state_bounds"], strict=True)
    rows = [[f"state `{name}`", interval(bounds)] for name, bounds in states]
    nominal = system["nominal_params"]
    rows += [
        [f"β `{name}`", f"{interval(bounds)} (nominal {nominal[i]:g})"]
        for i, (name, bounds) in enumerate(zip(system["param_names"], system["param_bounds"], strict=True))
    ]
    rows += [
        ["time-to-go τ", f"[0, {meta['horizon']:g}] s"],
        ["problem", system["problem"] + (" (reach-avoid)" if system.get("constraint") == "reach-avoid" else "")],
        [
            "network",
            f"SIREN {network['hidden_layers']} × {network['hidden_width']}, ω0 = {network['omega0']:g}, "
            f"β read as `{network.get('param_encoding', 'raw')}`",
        ],
        [
            "training (last stage)",
            f"{training['steps']:,} steps, {training['wall_clock_s'] / 60:.0f} min on {training['threads']} CPU "
            f"thread(s), {training['samples_per_s']:,} samples/s, torch {training['torch']}",
        ],
        [
            "HJI residual on uniform samples (mean / 99th percentile)",
            f"{residual['mean_abs_residual']:.4f} / {residual['p99_abs_residual']:.3f}",
        ],
        ["code version", f"`{meta['code_version']}`"],
        ["weights (SHA-256)", f"`{meta['weights_sha256'][:16]}…`"],
    ]
    return table(["", "range"], rows) + "\n\nTrained with:\n\n" + code_block(TRAINING_COMMANDS[scenario])


def grid_agreement(scenario: str) -> str:
    """The model against its grid truth, as stored by the grid-agreement command."""
    meta = load_metadata(scenario)
    grid = meta["validation"].get("grid")
    if grid is None:
        raise ValueError(f"{scenario}'s model.json has no grid validation")
    shape = " × ".join(str(n) for n in grid["grid_shape"])
    intro = f"Truth: {grid['solver']}, a {shape} grid. "
    if scenario == "air3d":
        intro += (
            f"Compared at τ = T on {interval(grid['compare_box'][0])}² × [−π, π); the IoU leaves out the band "
            f"|V_grid| < {grid['band_left_out']:g}, whose sign is numerical noise. False-safe: the share of the "
            "grid's tube the model calls safe; false-unsafe: the share of the grid's safe set it calls unsafe; "
            "control agreement near the boundary (|V_grid| < 0.05): sign of the bang-bang control, and weighted "
            "by the control's effect."
        )
        header = [
            "β",
            "IoU",
            "IoU, no band",
            "false-safe",
            "false-unsafe",
            "MSE of V",
            "control agreement: sign / weighted",
            "grid tube",
            "model tube",
        ]
        rows = [
            [
                f"{r['beta']:+.2f}",
                f"{r['iou']:.3f}",
                f"{r['iou_all']:.3f}",
                percent(r["false_safe"]),
                percent(r["false_unsafe"]),
                f"{r['mse']:.1e}",
                f"{percent(r['control_agreement'], 1)} / {percent(r['weighted_control_agreement'], 1)}",
                percent(r["grid_volume_fraction"]),
                percent(r["network_volume_fraction"]),
            ]
            for r in grid["rows"]
        ]
    else:
        intro += (
            "One 2D solve per (human position, belief), on [−2.5, 2.5]²; the tubes are compared on the "
            "workspace [−2, 2]². *Missed*: the share of the true tube the model calls unreachable (the unsafe "
            "error for the robot); *extra*: the share of the true outside that the model puts in its tube. The "
            "grid is itself checked against sampled forward trajectories of the human (*grid misses*: the "
            "share of the points they visit that the grid calls unreachable)."
        )
        header = ["human at", "belief b", "τ", "IoU", "missed", "extra", "grid misses", "model misses"]
        rows = [
            [
                f"({r['human_x']:g}, {r['human_y']:g})",
                f"{r['belief']:g}",
                f"{r['tau']:g} s",
                f"{r['iou']:.3f}",
                percent(r["false_safe"]),
                percent(r["false_unsafe"]),
                percent(r["grid_misses"], 3),
                percent(r["model_misses"], 3),
            ]
            for r in grid["rows"]
        ]
    return (
        intro
        + "\n\n"
        + table(header, rows)
        + "\n\nReproduce (needs the `verify` extra):\n\n"
        + code_block([GRID_COMMANDS[scenario]])
    )


def rollout_validation(scenario: str) -> str:
    """The model against its own optimal play (rollouts of u*, d*), and its certificate."""
    meta = load_metadata(scenario)
    rollouts = meta["validation"]["rollouts"]
    certificate = meta["certification"]
    avoid = meta["system"]["problem"] == "avoid"
    accepted, rejected = ("safe", "unsafe") if avoid else ("reachable", "unreachable")
    sign = ">" if avoid else "<"
    rows = [
        [
            f"{rollouts['samples']:,} uniform samples, dt = {rollouts['dt']:g} s",
            percent(rollouts["false_safe_rate"]),
            percent(rollouts["false_unsafe_rate"]),
            percent(rollouts["accepted_fraction"], 1),
        ]
    ]
    validation = table(
        [
            "rollout validation",
            f"called {accepted}, contradicted by its rollout",
            f"called {rejected}, contradicted",
            f"called {accepted} (of the box)",
        ],
        rows,
    )
    cert_rows = [
        ["level δ", f"{certificate['level']:+.4f} (the verdict {{V {sign} δ}})"],
        ["holds over", f"{meta['horizon']:g} s, the model's horizon T (each rollout runs that long)"],
        ["adversary", certificate["adversary"]],
        ["ε (share of the certified set that may fail)", f"{certificate['epsilon']:.2e}"],
        ["confidence", f"1 − {_failure_probability(certificate['confidence']):g}"],
        ["fresh rollouts, violations", f"{certificate['samples']:,}, {certificate['violations']}"],
        [f"learned / certified {accepted} share of the box", _shares(certificate)],
        ["rollout step, wall-clock", f"dt = {certificate['dt']:g} s, {certificate['seconds']:.0f} s"],
    ]
    return (
        validation
        + "\n\n**Certificate against the model's own play** (scenario optimisation, `certification`):\n\n"
        + table(["", ""], cert_rows)
        + "\n\nReproduce both:\n\n"
        + code_block([verify_command(scenario, meta)])
    )


def _shares(certificate: dict[str, Any]) -> str:
    return f"{percent(certificate['learned_safe_fraction'], 1)} / {percent(certificate['certified_safe_fraction'], 1)}"


def closed_loop(scenario: str) -> str:
    """The closed-loop certificate: the filtered loop against the search-based falsifier."""
    meta = load_metadata(scenario)
    closed = meta["closed_loop_certification"]
    rows = [
        ["adversary", closed["adversary"]],
        ["policy", closed["policy"]],
        ["level (filter threshold and starts)", f"{closed['level']:+.4f}"],
        ["holds over (episode)", f"{closed['horizon_s']:g} s at dt = {closed['dt']:g} s"],
        ["certified starts, violations", f"{closed['samples']:,}, {closed['violations']}"],
        ["ε", f"{closed['epsilon']:.2e}"],
        ["confidence", f"1 − {_failure_probability(closed['confidence']):g}"],
        ["worst outcome found (min l)", f"{closed['worst_outcome']:+.4f}"],
        ["wall-clock", f"{closed['seconds']:.0f} s"],
    ]
    return (
        table(["", ""], rows)
        + "\n\nReproduce (it takes about the wall-clock above on a 2-core CPU):\n\n"
        + code_block([closed_loop_command(scenario, meta)])
    )


def robot_closed_loop(scenario: str, key: str = "robot_closed_loop_certification") -> str:
    """A robot's closed-loop certificate: the policy under its filter against the env's falsified human
    (``key``: the default crossings, or ``robot_closed_loop_certification_near``: the near starts)."""
    closed = load_metadata(scenario)[key]
    counted = "starts called safe, collisions" if "starts_drawn" in closed else "falsified starts, collisions"
    worst = closed["worst_clearance"]
    rows = [
        ["adversary", closed["adversary"]],
        ["policy", closed["policy"]],
        ["starts", closed["starts"]],
        ["episode", f"{closed['horizon_s']:g} s at dt = {closed['dt']:g} s"],
    ]
    if "starts_drawn" in closed:
        rows.append(
            [
                "starts drawn, called unsafe (of them collide)",
                f"{closed['starts_drawn']:,}, {closed['starts_called_unsafe']} "
                f"({closed['collisions_from_unsafe_starts']})",
            ]
        )
    rows += [
        [counted, f"{closed['samples']:,}, {closed['violations']}"],
        ["ε", f"{closed['epsilon']:.2e}"],
        ["confidence", f"1 − {closed['failure_probability']:g}"],
        ["worst clearance found", "none" if worst is None else f"{worst:+.3f} m"],
        ["wall-clock", f"{closed['seconds']:.0f} s"],
    ]
    return (
        table(["", ""], rows)
        + "\n\nReproduce (about the wall-clock above on a 2-core CPU):\n\n"
        + code_block([robot_closed_loop_command(closed)])
    )


def robot_closed_loop_near(scenario: str) -> str:
    """The robot's closed-loop certificate from the near starts, against the belief-moving pursuit."""
    return robot_closed_loop(scenario, "robot_closed_loop_certification_near")


def robot_closed_loop_command(closed: dict[str, Any]) -> str:
    """The command that reproduces a stored robot closed-loop certificate (``--starts``: the starts
    drawn, of which the certificate counts those the filter calls safe)."""
    search = closed.get("search", {})
    flags = [f"--starts {closed.get('starts_drawn', closed['samples'])}", f"--seed {closed['seed']}"]
    if closed.get("start_set", "crossing") != "crossing":
        flags.append(f"--start-set {closed['start_set']}")
    if closed.get("strategy", "open_loop") != "open_loop":
        flags.append(f"--strategy {closed['strategy']}")
    if "lead_s" in search and not math.isclose(search["lead_s"], 0.5):
        flags.append(f"--lead {search['lead_s']:g}")
    names = [name for name in ("segments", "samples", "rounds", "chunk_starts") if name in search]
    flags += [f"--{name.replace('_', '-')} {search[name]}" for name in names]
    return "python -m filters.assurance.robot_falsify " + " ".join(flags) + " --write"


def path_tolerance(scenario: str) -> str:
    """The trajectory check's only margin: the tube's own error against sampled human paths."""
    meta = load_metadata(scenario)
    tolerance = meta["validation"]["path_tolerance"]
    picked = [i for i, t in enumerate(tolerance["times"]) if math.isclose(t * 4, round(t * 4)) or i == 1]
    rows = [[f"{tolerance['times'][i]:g} s", f"{tolerance['tolerance'][i]:.4f}"] for i in picked]
    return (
        f"{tolerance['how']}.\n\n"
        + table(["time-to-go", "tolerance on V"], rows)
        + "\n\nReproduce:\n\n"
        + code_block([PATH_TOLERANCE_COMMAND])
    )


TABLES = {
    "coverage": coverage,
    "grid": grid_agreement,
    "rollouts": rollout_validation,
    "closed-loop": closed_loop,
    "robot-closed-loop": robot_closed_loop,
    "robot-closed-loop-near": robot_closed_loop_near,
    "path-tolerance": path_tolerance,
}


def render(scenario: str, which: str) -> str:
    """One table of one card, as Markdown."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown shipped model {scenario!r}; expected one of {SCENARIOS}")
    if which not in TABLES:
        raise ValueError(f"unknown model-card table {which!r}; expected one of {sorted(TABLES)}")
    return TABLES[which](scenario)


def trust_row(scenario: str) -> dict[str, str]:
    """The figures of the README's trust table for one model (the docs tests hold the README to them)."""
    meta = load_metadata(scenario)
    certificate, closed = meta["certification"], meta["closed_loop_certification"]
    return {
        "level": f"{certificate['level']:+.3f}",
        "certified": percent(certificate["certified_safe_fraction"], 1),
        "closed_loop_epsilon": f"{100 * closed['epsilon']:.2g} %",  # two significant digits: 1 %, 1.3 %
        "closed_loop_horizon": f"{closed['horizon_s']:g} s",
    }


def repository_root() -> Path:
    return Path(__file__).resolve().parents[2]
