"""The vector form of ParamHumanRobot-v0: N robots crossing N walking humans, stepped as arrays.

Each step repeats :meth:`safe_envs.envs.human_robot.ParamHumanRobotEnv._step` on (M, …) arrays;
resets, the κ schedules and drawing are the single env's (see :mod:`safe_envs.vector.base`). The
human's von Mises heading is drawn from each sub-env's generator in turn, as its single env draws
it.
"""

from __future__ import annotations

import numpy as np

from safe_envs.envs.human_robot import BELIEF_FLOOR, WORKSPACE, ParamHumanRobotEnv, dubins_rate
from safe_envs.envs.human_robot_steering import MAX_TURN_RATE, steer_towards
from safe_envs.envs.human_robot_walker import (
    HUMAN_ARRIVAL_RADIUS,
    check_adversary_input,
    detour_heading,
    external_heading,
    sidestep_chases,
)
from safe_envs.systems.human_robot import von_mises_density
from safe_envs.vector.base import ParamVectorEnv, StepRows
from safe_envs.vector.scalar_twins import vector_norms, wrap_angle_as_float


class HumanRobotVectorEnv(ParamVectorEnv):
    """``gym.make_vec("ParamHumanRobot-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``.

    Arguments, spaces, rewards and info are those of :class:`ParamHumanRobotEnv`, per sub-env;
    ``robot`` (N, 3), ``human`` (N, 2), ``belief``, ``human_heading``, ``last_turn``,
    ``concentration`` (N,) and ``beta`` (N, 3) hold the state; ``adversary_input`` (N,) the
    ``"external"`` walker's s, set with :meth:`set_adversary_inputs`; ``sidestep_steps`` (N,) the
    steps the ``"sidestep"`` walker has headed for its robot.
    """

    single_env_class = ParamHumanRobotEnv
    system_state_field = None  # the FRT's state is no state the env integrates
    beta_is_scheduled = False  # β is the human's position and the robot's belief
    state_fields = {
        "robot": (3,),
        "human": (2,),
        "belief": (),
        "human_heading": (),
        "last_turn": (),
        "concentration": (),
        "beta": (3,),
        "adversary_input": (),
        "sidestep_steps": (),
    }

    def set_adversary_inputs(self, values: np.ndarray) -> None:
        """s ∈ [−1, 1] per sub-env, (N,), for the next steps of the ``"external"`` walker (heading
        goal + w(b)·s); as the single env's ``set_adversary_input``, for every sub-env at once."""
        if self.single_env.walker != "external":
            raise ValueError(
                f"set_adversary_inputs drives the 'external' walker; this env's walker is {self.single_env.walker!r}"
            )
        values = check_adversary_input(values)
        if values.shape != (self.num_envs,):
            raise ValueError(
                f"set_adversary_inputs takes one s per sub-env, shape ({self.num_envs},), got {values.shape}"
            )
        self.adversary_input[:] = values

    def safety_states(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The robot positions (p_x, p_y), where the humans' FRTs are queried, (M, 2)."""
        return self.robot[self._all_rows(rows), :2].copy()

    def motion_states(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The robots' poses (x, y, θ), from which the motion model predicts, (M, 3)."""
        return self.robot[self._all_rows(rows)].copy()

    def nominal_filter_betas(self) -> np.ndarray:
        """(h_x, h_y, 1.0) per sub-env: the human's current position, the confidence frozen at b = 1."""
        return np.concatenate([self.human, np.ones((self.num_envs, 1))], axis=1)

    def actions_from_gradients(self, gradients: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Turn each robot towards increasing V: heading atan2(∇V), 4 · heading error, saturated, (N, 1)."""
        gradients = np.asarray(gradients, dtype=np.float64)
        desired = np.arctan2(gradients[:, 1], gradients[:, 0])
        return np.asarray(steer_towards(desired, self.robot[:, 2]), dtype=np.float32)[:, None]

    def _update_beliefs(self, belief: np.ndarray, observed: np.ndarray, goal_heading: np.ndarray) -> np.ndarray:
        """``HumanFRT.update_belief`` for arrays: one Bayesian update of b = P(κ_high) per sub-env."""
        offset = observed - goal_heading
        like_high = von_mises_density(offset, self.system.confidence_high)
        like_low = von_mises_density(offset, self.system.confidence_low)
        evidence = belief * like_high + (1 - belief) * like_low
        return belief * like_high / evidence

    def _step_rows(self, rows: np.ndarray, actions: np.ndarray) -> StepRows:
        """The single env's ``_step`` for ``rows``: the human walks, the robot drives, the belief
        follows the human's observed heading, and the step is scored."""
        env, dt = self.single_env, self.dt
        robot, human, beta = self.robot[rows], self.human[rows], self.beta[rows]
        belief, human_heading = self.belief[rows], self.human_heading[rows]
        turn = np.clip(actions[:, 0], -MAX_TURN_RATE, MAX_TURN_RATE)
        previous_goal_distance = vector_norms(env.robot_goal - robot[:, :2])

        # The human: heading ~ von Mises(intended heading, κ(t)), speed v_H, unless arrived.
        concentration = self.schedules(rows, self.steps[rows])[:, 0]
        goal_heading = self.system.goal_heading(human)
        heading = self._human_headings(rows, robot, human, beta, goal_heading, concentration)
        new_human = self._walk_humans(human, beta, heading)

        # The robot.
        robot = robot + dt * dubins_rate(robot, turn)
        robot[:, 2] = wrap_angle_as_float(robot[:, 2])

        # The belief, from the heading the robot observes.
        belief, human_heading = self._observe_humans(human, new_human, belief, human_heading, goal_heading)
        human = new_human
        steps = self.steps[rows] + 1
        beta = np.concatenate([human, belief[:, None]], axis=1)

        events = self._events(robot, human)
        reward, terminated, truncated = self._score(events, previous_goal_distance, turn, steps)
        self.robot[rows], self.human[rows], self.beta[rows], self.steps[rows] = robot, human, beta, steps
        self.belief[rows], self.human_heading[rows] = belief, human_heading
        self.last_turn[rows], self.concentration[rows] = turn, concentration
        info = self._step_info(events, beta, belief, concentration, robot, human, human_heading, steps)
        return self._observe(robot, human, human_heading, belief), reward, terminated, truncated, info

    def _human_headings(
        self,
        rows: np.ndarray,
        robot: np.ndarray,
        human: np.ndarray,
        beta: np.ndarray,
        goal_heading: np.ndarray,
        concentration: np.ndarray,
    ) -> np.ndarray:
        """The heading each human walks at this step, (M,), by the env's walker. The von Mises
        heading is drawn from every sub-env's generator in turn, whatever the walker, as the single
        env draws it."""
        env, system = self.single_env, self.system
        intended = detour_heading(
            human,
            goal_heading,
            env.obstacle_center,
            env.obstacle_radius,
            env.detour_clearance,
            env.detour_trigger_range,
        )
        generators = self.generators(rows)
        heading = np.array(
            [
                generator.vonmises(mu, kappa)
                for generator, mu, kappa in zip(generators, intended, concentration, strict=True)
            ],
            dtype=np.float64,
        )
        if env.walker == "arc_pursuit":  # within the arc the FRT predicts at the robot's current belief
            heading = _arc_pursuit_headings(human, robot[:, :2], goal_heading, system.heading_half_width(human, beta))
        elif env.walker == "external":  # the caller's s within the arc at the current belief
            heading = external_heading(goal_heading, system.heading_half_width(human, beta), self.adversary_input[rows])
        elif env.walker == "sidestep":  # straight for the robot within sidestep_range, for sidestep_time
            chased = self.sidestep_steps[rows]
            chasing = sidestep_chases(human, robot[:, :2], chased, env.sidestep_step_limit, env.sidestep_range)
            if env.sidestep_within_arc:  # the bearing clipped to the admitted arc, as the scalar env's
                chase = _arc_pursuit_headings(human, robot[:, :2], goal_heading, system.heading_half_width(human, beta))
            else:
                offset = robot[:, :2] - human
                chase = np.arctan2(offset[:, 1], offset[:, 0])
            heading = np.where(chasing, chase, heading)
            self.sidestep_steps[rows] = np.where(chasing, chased + 1.0, chased)
        return heading

    def _walk_humans(self, human: np.ndarray, beta: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """The humans' positions after one Euler step at ``heading``, (M, 2): speed v_H unless
        arrived at the goal, integrated backwards through the FRT's dynamics, kept in the workspace."""
        env, system = self.single_env, self.system
        arrived = vector_norms(env.human_goal - human) <= HUMAN_ARRIVAL_RADIUS
        speed = np.where(arrived, 0.0, system.speed)
        velocity = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        human_rate = -system.dynamics(human, velocity, None, beta)  # the FRT runs time backwards
        return np.clip(human + self.dt * human_rate, -WORKSPACE, WORKSPACE)

    def _observe_humans(
        self,
        human: np.ndarray,
        new_human: np.ndarray,
        belief: np.ndarray,
        human_heading: np.ndarray,
        goal_heading: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The beliefs and observed headings after the humans stepped from ``human`` to
        ``new_human``, (M,) each; unchanged where a human did not move."""
        displacement = new_human - human
        moved = np.hypot(displacement[:, 0], displacement[:, 1]) > 1e-9
        human_heading = np.where(moved, np.arctan2(displacement[:, 1], displacement[:, 0]), human_heading)
        updated = np.clip(self._update_beliefs(belief, human_heading, goal_heading), BELIEF_FLOOR, 1 - BELIEF_FLOOR)
        return np.where(moved, updated, belief), human_heading

    def _events(self, robot: np.ndarray, human: np.ndarray) -> dict[str, np.ndarray]:
        """The distances and event flags of each sub-env after its step, (M,) each."""
        env = self.single_env
        distance = vector_norms(robot[:, :2] - human)
        goal_distance = vector_norms(env.robot_goal - robot[:, :2])
        return {
            "distance": distance,
            "goal_distance": goal_distance,
            "collision": distance <= env.collision_radius,
            "goal_reached": goal_distance <= env.goal_radius,
            "out_of_bounds": np.any(np.abs(robot[:, :2]) > WORKSPACE, axis=1),
            "robot_in_obstacle": vector_norms(robot[:, :2] - env.obstacle_center) < env.obstacle_radius,
        }

    def _score(
        self, events: dict[str, np.ndarray], previous_goal_distance: np.ndarray, turn: np.ndarray, steps: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reward, terminated and truncated per sub-env, (M,) each, as the single env scores a step."""
        env = self.single_env
        collision, goal_reached, out_of_bounds = events["collision"], events["goal_reached"], events["out_of_bounds"]
        reward = env.progress_weight * (previous_goal_distance - events["goal_distance"]) - env.turn_penalty * turn**2
        reward = np.where(goal_reached, reward + env.goal_bonus, reward)
        reward = np.where(collision | out_of_bounds, reward - env.collision_penalty, reward)
        terminated = collision | goal_reached | out_of_bounds
        truncated = ~terminated & (steps >= self.max_steps)
        return reward, terminated, truncated

    def _step_info(
        self,
        events: dict[str, np.ndarray],
        beta: np.ndarray,
        belief: np.ndarray,
        concentration: np.ndarray,
        robot: np.ndarray,
        human: np.ndarray,
        human_heading: np.ndarray,
        steps: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """The single env's step info, one row per sub-env."""
        env, distance = self.single_env, events["distance"]
        obstacle = np.array([*env.obstacle_center, env.obstacle_radius])
        return {
            "beta": beta,
            "belief": belief,
            "concentration": concentration,
            "cost": np.where(events["collision"], 1.0, 0.0),
            "collision": events["collision"],
            "goal_reached": events["goal_reached"],
            "out_of_bounds": events["out_of_bounds"],
            "robot_in_obstacle": events["robot_in_obstacle"],
            "state": robot[:, :2].copy(),
            "time": steps * self.dt,
            "human": np.concatenate([human, human_heading[:, None]], axis=1),
            "robot": robot,
            "distance": distance,
            "clearance": distance - env.collision_radius,
            "obstacle": np.tile(obstacle, (len(beta), 1)),
        }

    def _observe(
        self, robot: np.ndarray, human: np.ndarray, human_heading: np.ndarray, belief: np.ndarray
    ) -> np.ndarray:
        goal_offset = self.single_env.robot_goal - robot[:, :2]
        human_offset = human - robot[:, :2]
        columns = [robot[:, 0], robot[:, 1], np.cos(robot[:, 2]), np.sin(robot[:, 2]), goal_offset[:, 0]]
        columns += [goal_offset[:, 1], human[:, 0], human[:, 1], np.cos(human_heading), np.sin(human_heading)]
        columns += [human_offset[:, 0], human_offset[:, 1], belief]
        return np.stack(columns, axis=1).astype(np.float32)


def _arc_pursuit_headings(
    human: np.ndarray, robot: np.ndarray, goal_heading: np.ndarray, half_width: np.ndarray
) -> np.ndarray:
    """The bearings from the humans (M, 2) to their robots' positions (M, 2), each clipped to the
    arc of ``half_width`` round its ``goal_heading``: batched
    :func:`safe_envs.envs.human_robot_walker.arc_pursuit_heading`."""
    offset = robot - human
    bearing = np.arctan2(offset[:, 1], offset[:, 0])
    return goal_heading + np.clip(wrap_angle_as_float(bearing - goal_heading), -half_width, half_width)
