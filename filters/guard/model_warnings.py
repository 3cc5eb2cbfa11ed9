"""The warnings a filter gives when it is bound to an env where its model's guarantee does not hold.

:func:`warn_about_model` reads the model's own records (``model.json``): a model without a
certificate, at a threshold below its measured error; and episodes longer than the model's
horizon on a tube that its measurement says still grows at the horizon. Each warning is given
once per model in a process, and says what to do: the hint names the verify command line as
plain text (the command itself lives in ``filters.assurance``, a layer above this one).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from filters.model.file_format import TubeGrowth, grid_error
from filters.model.value_function import MODELS_DIR

__all__ = ["warn_about_model"]

#: the warnings about models given in this process, by (kind, model[, episode length]): each once
_WARNED: set[tuple[Any, ...]] = set()


def warn_about_model(vf: Any, core: Any, threshold: float, sign: float) -> None:
    """Warn (once per model in a process) where the records of ``vf``'s model say that the filter's
    guarantee does not cover its use on ``core`` at ``threshold`` (``sign``: the margin's, +1 avoid,
    −1 reach): no certificate behind the threshold, or episodes that outlast a tube which still
    grows at the model's horizon. A model that records nothing measured about its tube gets no
    warning about it. Called from :meth:`SafetyFilter.check_env`, whose caller the warning names."""
    metadata = getattr(vf, "metadata", None) or {}
    model = _model_identity(vf)
    if "certification" not in metadata:
        error = grid_error(metadata)
        if error is None or threshold < error:
            _warn_once(("uncertified", model), _uncertified_message(vf, threshold, error))
    growth = TubeGrowth.recorded(metadata)
    episode = getattr(core, "max_time", None)
    # the receding filter (V at T at every step) leans on the tube at T being invariant; an env
    # that sets its own time-to-go (a countdown, a look-ahead) does not
    if growth is None or not growth.still_grows or episode is None or core.safety_horizon is not None:
        return
    episode = float(episode)
    if episode <= vf.horizon + 1e-9:
        return
    closed = metadata.get("closed_loop_certification") or {}
    if closed.get("horizon_s", 0.0) >= episode - 1e-9 and threshold >= sign * closed["level"] - 1e-12:
        return  # a closed-loop certificate covers episodes this long at this threshold
    _warn_once(("tube", model, episode), _growing_tube_message(vf, growth, episode))


def _uncertified_message(vf: Any, threshold: float, error: float | None) -> str:
    measured = (
        f"it lies below the model's own measured error, an RMS |V − V_grid| of {error:.3g} (validation.grid)"
        if error is not None
        else "nothing the model records bounds its error at the tube's boundary"
    )
    return (
        f"the safety filter runs on {_model_name(vf)}, which has no certification record, at a threshold "
        f"of {threshold:g} that no certificate backs: {measured}. Certify the model "
        f"(`{_verify_hint(vf, '--certify --write')}`; the filter then takes the certified level as its "
        "threshold) or raise the threshold to the certified level"
    )


def _growing_tube_message(vf: Any, growth: TubeGrowth, episode: float) -> str:
    return (
        f"episodes of {episode:g} s outlast the horizon T = {vf.horizon:g} s of {_model_name(vf)}, whose tube "
        f"still grows at T: {100 * growth.net_per_s:.2f} % ± {100 * growth.stderr_per_s:.2f} % of the box "
        "joins it per second (validation.tube_convergence), so the set the filter keeps to is not invariant "
        "and its guarantee covers T ahead, not the whole episode. Make episodes no longer than T (max_time), "
        "train the model over a longer horizon, or certify the closed loop over the episode "
        f"(`{_verify_hint(vf, f'--adversary falsifier --horizon {episode:g} --write')}`)"
    )


def _warn_once(key: tuple[Any, ...], message: str) -> None:
    if key in _WARNED:
        return
    _WARNED.add(key)
    # 5: the caller of the wrapper (or of check_env's caller), through check_env, warn_about_model
    warnings.warn(message, UserWarning, stacklevel=5)


def _model_identity(vf: Any) -> Any:
    """The model a value function holds: its folder, else the object (a view: the one it views)."""
    directory = getattr(vf, "directory", None)
    if directory is not None:
        return str(Path(directory).resolve())
    return id(getattr(vf, "original", vf))


def _is_shipped(vf: Any) -> bool:
    directory = getattr(vf, "directory", None)
    return directory is not None and Path(directory).resolve() == (MODELS_DIR / vf.scenario).resolve()


def _model_name(vf: Any) -> str:
    if _is_shipped(vf):
        return f"the shipped {vf.scenario} model"
    directory = getattr(vf, "directory", None)
    return f"the {vf.scenario} model in {directory}" if directory is not None else f"a {vf.scenario} model"


def _verify_hint(vf: Any, options: str) -> str:
    """The verify command line for this model, as text for the user to run: the command belongs to
    ``filters.assurance`` (layer 4), which this module does not import."""
    directory = getattr(vf, "directory", None)
    model = "" if directory is None or _is_shipped(vf) else f" --model {directory}"
    return f"python -m filters.assurance.verify {vf.scenario}{model} {options}"
