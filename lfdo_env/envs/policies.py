"""The baseline wrapper: a policy that makes an env follow the paper's controller."""

from __future__ import annotations

import numpy as np

from ..core import kernel as kn


class ReferencePolicy:
    """Actions that reproduce the paper's reference controller in an lfdo_env env.

    Works with :class:`~lfdo_env.envs.parallel.LeaderFollowerParallelEnv` (returns a dict
    agent -> action) and :class:`~lfdo_env.envs.gym_env.LeaderFollowerGymEnv` (returns the
    concatenated action vector); wrappers are looked through with ``.unwrapped``.

    - residual mode: zeros (the reference runs inside the simulation at the integration
      rate, so this is exact);
    - direct mode: the reference input ``u_ref_i`` at the current time (the start of the
      next control step), held over the step and clipped to ``[-u_max, u_max]``. It
      differs from the continuous-time reference by the zero-order hold only (see the
      env docstring for how close).

    ``policy(obs=None)`` or ``policy.act(obs=None)``; the observation is not needed (the
    reference input is read from the env, a quantity each follower knows locally).
    """

    def __init__(self, env):
        self.env = env
        base = getattr(env, "unwrapped", env)
        self._gym = hasattr(base, "par_env")
        self._par = base.par_env if self._gym else base

    def _actions(self) -> np.ndarray:
        par = self._par
        if par.control == "residual":
            a = np.zeros((par.n, par.dim), dtype=np.float32)
        else:
            a = np.clip(par.batch.out[0, kn.OUT_UREF], -par.u_max, par.u_max).astype(np.float32)
        return a

    def act(self, obs=None):
        a = self._actions()
        if self._gym:
            return a.reshape(-1)
        return dict(zip(self._par.possible_agents, a))

    __call__ = act
