"""Classic-control tasks of the paper (appendix D): CartPole and continuous Mountain Car."""

from __future__ import annotations

import gymnasium as gym

from rqcli.tasks.base import Metric, Task, scalar

THETA_LIMIT = 0.2095  # CartPole's termination angle (12 degrees), as in appendix eq. (29)


def _cartpole_features(env, obs, action, next_obs, env_reward, info):
    # State after the step: x, x_dot, theta, theta_dot (obs layout of CartPole-v1).
    x, x_dot, theta, theta_dot = (float(v) for v in next_obs)
    return {"x": x, "x_dot": x_dot, "theta": theta, "theta_dot": theta_dot, "abs_x": abs(x)}


def _make_cartpole(render_mode=None):
    return gym.make("CartPole-v1", render_mode=render_mode)


CARTPOLE = Task(
    name="cartpole",
    env_id="CartPole-v1",
    description="Balance the pole for 500 steps; add-on: keep the cart at the centre.",
    make_env=_make_cartpole,
    features=_cartpole_features,
    # basic r = 1 - 10 |theta| / 0.2095   (survival + balancing, appendix eqs. 28-29)
    basic=lambda f, env_reward: 1.0 - 10.0 * abs(f["theta"]) / THETA_LIMIT,
    basic_text="1 - 10|theta|/0.2095",
    max_episode_steps=500,
    metrics=(
        Metric("abs_x", "abs_x", "mean", "mean |x| of the cart"),
        Metric("mean_x", "x", "mean", "mean x of the cart"),
    ),
    success=lambda term, trunc, length, f, info: length >= 500 and not term,
    success_text="500 steps without falling",
    default_addon="cartpole_center.yaml",
    addon_text="-|x|/2.4",
    feature_names=("x", "x_dot", "theta", "theta_dot", "abs_x"),
)


def _mountaincar_features(env, obs, action, next_obs, env_reward, info):
    position, velocity = (float(v) for v in next_obs)
    force = scalar(action)  # the raw action's sign is what the add-on asks about
    return {
        "position": position,
        "velocity": velocity,
        "force": force,
        "neg_force": float(force < 0),
        "at_goal": float(position >= env.goal_position and velocity >= env.goal_velocity),
    }


def _make_mountaincar(render_mode=None):
    return gym.make("MountainCarContinuous-v0", render_mode=render_mode)


MOUNTAINCAR = Task(
    name="mountaincar",
    env_id="MountainCarContinuous-v0",
    description="Reach the goal on the right hill with little energy; add-on: avoid pushing left.",
    make_env=_make_mountaincar,
    features=_mountaincar_features,
    # basic r = 100 * [goal] - 0.1 f^2   (the env's own reward, appendix eqs. 30-31)
    basic=lambda f, env_reward: float(env_reward),
    basic_text="100*[goal] - 0.1 f^2 (env reward)",
    max_episode_steps=999,
    metrics=(Metric("n_neg", "neg_force", "sum", "number of steps with force < 0"),),
    success=lambda term, trunc, length, f, info: bool(term and f.get("at_goal", 0.0) > 0),
    success_text="goal reached within 999 steps",
    default_addon="mountaincar_no_negative.py",
    addon_text="-0.1*[f < 0]",
    feature_names=("position", "velocity", "force", "neg_force", "at_goal"),
    terminates_at="goal",
)
