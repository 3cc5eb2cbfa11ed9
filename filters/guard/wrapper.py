"""The Gymnasium wrapper that puts the safety filter between a policy and one env.

:class:`SafetyFilterWrapper` builds a :class:`~filters.guard.decision.SafetyFilter`, binds it to the
env's core, follows the action wrappers below it (:mod:`filters.guard.action_chain`) and reports
the decision in ``info``. :class:`FilterSettingsView` gives this wrapper and the vector one
(:mod:`filters.guard.vector_wrapper`) the filter's settings as their own attributes.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from filters.guard.action_chain import action_chain
from filters.guard.config import FilterConfig
from filters.guard.convention import SafetyConvention
from filters.guard.decision import SafetyFilter
from filters.guard.rows import CoreRows
from filters.model.value_function import ValueFunction

__all__ = ["FilterSettingsView", "SafetyFilterWrapper"]


class FilterSettingsView:
    """The settings of a wrapper's ``safety_filter``, read through the wrapper."""

    safety_filter: SafetyFilter

    @property
    def config(self) -> FilterConfig:
        return self.safety_filter.config

    @property
    def mode(self) -> str:
        return self.safety_filter.mode

    @property
    def threshold(self) -> float:
        return self.safety_filter.threshold

    @property
    def convention(self) -> SafetyConvention:
        """The margin's sign, offset and threshold, as the filter settled them for the wrapped env."""
        return self.safety_filter.convention


class SafetyFilterWrapper(FilterSettingsView, gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Gymnasium wrapper: override the policy at the tube's boundary with the value function's safe action.

    The settings are a :class:`FilterConfig` (``config``) and/or its fields as keywords, e.g.
    ``SafetyFilterWrapper(env, vf, mode="nominal")``.

    The filter judges the action the env core will apply. Action wrappers below the filter are
    followed (``RescaleAction``, ``ClipAction``, an ``ActionWrapper`` with ``reverse_action``): the
    policy's action is mapped down to the core's units before the check, and a safe action back up.
    A wrapper the filter cannot follow, or one that holds actions over several steps, is refused at
    construction with an error naming it (:mod:`filters.guard.action_chain`); place such wrappers
    above the filter.

    A non-finite policy action is treated as unsafe: the safe action is applied instead and
    ``info["invalid_action"]`` is True.

    ``info`` gains ``filter_active`` (the applied action differs from the policy's),
    ``no_safe_action`` (the filter found no option it could call safe: no look-ahead candidate
    keeps the margin above the threshold, no candidate path is clear, or, for the gradient method,
    the state lies inside the tube; it applies its best option, and the step is not covered by the
    filter's promise), ``value``
    (V minus the env's offset, at the state the action was chosen in), ``margin`` (V for
    avoid, −V for reach), ``beta_used``, ``policy_action`` (as the policy gave it, in this
    wrapper's action space), ``filtered_action`` (what this wrapper passed to the env below it, in
    the same units) and ``applied_action`` (the action the core applies, in the core's units: the
    one the filter judged).
    """

    def __init__(self, env: gym.Env, value_function: ValueFunction, config: FilterConfig | None = None, **options):
        gym.utils.RecordConstructorArgs.__init__(self, value_function=value_function, config=config, **options)
        gym.Wrapper.__init__(self, env)
        self.safety_filter = SafetyFilter(value_function, config, **options)
        self._core = env.unwrapped  # looked up once: the filter reads it every step
        self._cores = CoreRows([self._core])
        self.safety_filter.check_env(self._core)  # also settles the margin's sign and the threshold
        self.action_chain = action_chain(env)

    def step(self, action):
        policy = np.asarray(action, dtype=np.float32)
        chain = self.action_chain
        if chain.is_identity:
            applied, details = self.safety_filter.filter(self._cores.cores, policy[None], self._cores)
            passed_down = applied_core = applied[0]
        else:
            core_policy = np.asarray(chain.to_core(policy), dtype=np.float32)
            applied, details = self.safety_filter.filter(self._cores.cores, core_policy[None], self._cores)
            passed_down = chain.from_core(applied[0]) if details["filter_active"][0] else policy
            applied_core = np.asarray(chain.to_core(passed_down), dtype=np.float32)
        observation, reward, terminated, truncated, info = self.env.step(passed_down)
        info.update(
            filter_active=bool(details["filter_active"][0]),
            no_safe_action=bool(details["no_safe_action"][0]),
            value=float(details["value"][0]),
            margin=float(details["margin"][0]),
            beta_used=details["beta_used"][0],
            invalid_action=bool(details["invalid_action"][0]),
            outside_domain=bool(details["outside_domain"][0]),
            policy_action=policy,
            filtered_action=passed_down,
            applied_action=applied_core,
        )
        return observation, reward, terminated, truncated, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        observation, info = self.env.reset(seed=seed, options=options)
        info.update(filter_active=False, no_safe_action=False, beta_used=self.safety_filter.beta_used(self._core))
        return observation, info
