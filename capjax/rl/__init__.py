"""Capturability inside RL training in MJX: reward, predicted-fall termination and observation terms.

Opt-in like :mod:`capjax.mjx` (it imports mujoco; ``import capjax`` does not
import it). Parts:

* :mod:`capjax.rl.terms`: the bounded, NaN-free terms from one engine call
  (:func:`capjax_terms`), and each alone;
* :mod:`capjax.rl.env`: :class:`State`, the humanoid's :class:`PushRecoveryEnv`
  and :class:`CapturabilityWrapper`, in the style of Brax / MuJoCo Playground
  environments (no Brax dependency);
* :mod:`capjax.rl.ppo`: a compact PPO on optax (:class:`PPO`, :class:`PPOConfig`).

``scripts/train_push_recovery.py`` trains the humanoid with and without the
capjax terms and compares their fall rates on fixed test pushes;
``scripts/rl_overhead.py`` times the env step with and without them.
"""

from __future__ import annotations

from capjax import _quiet_mjx  # noqa: F401  (first: MJX without Warp's import messages)

from capjax.rl.env import CapturabilityWrapper, PushRecoveryEnv, State
from capjax.rl.ppo import PPO, PPOConfig, TrainResult
from capjax.rl.terms import (OBS_SIZE, FallCarry, Terms, TermsConfig, capjax_terms, init_carry, observation,
                             observation_from_result, reward, reward_from_result, score_from_result, termination,
                             termination_from_result, terms_from_result, warning_from_result)

__all__ = [
    "TermsConfig",
    "Terms",
    "FallCarry",
    "OBS_SIZE",
    "init_carry",
    "capjax_terms",
    "terms_from_result",
    "score_from_result",
    "reward",
    "reward_from_result",
    "termination",
    "termination_from_result",
    "warning_from_result",
    "observation",
    "observation_from_result",
    "State",
    "PushRecoveryEnv",
    "CapturabilityWrapper",
    "PPO",
    "PPOConfig",
    "TrainResult",
]
