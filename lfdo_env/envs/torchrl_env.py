"""A TorchRL ``EnvBase`` over the compiled batched core (VMAS-style, one agent group).

``make_torchrl_env(scenario, num_envs=E, ...)`` holds ``E`` leader-follower systems in a
:class:`~lfdo_env.envs.batched.BatchedEnv` (the same bookkeeping as the SB3 VecEnv) and
speaks TorchRL's multi-agent conventions (those of ``VmasEnv`` and
``PettingZooWrapper``):

=======================================  ==================  ================================
key                                      shape               meaning
=======================================  ==================  ================================
``("followers", "observation")``         ``[E, N, obs_dim]`` float32, as ``make_env``'s
``("followers", "action")``              ``[E, N, dim]``     float32, the env's action box
``("followers", "reward")``              ``[E, N, 1]``       float32
``("followers", "info", "reward_pos")``  ``[E, N, 1]``       the reward's three terms
 (also ``reward_vel``, ``reward_u``)                         (zeros after a reset)
``("followers", "done")``, ...           ``[E, N, 1]``       bool; also ``terminated``,
                                                             ``truncated``
``"done"``, ``"terminated"``,            ``[E, 1]``          bool (every follower of an env
``"truncated"``                                              ends together)
``"state"``                              ``[E, state_dim]``  float32 global state
                                                             (``Features.state``)
=======================================  ==================  ================================

``batch_size`` is ``[E]``; ``env.group_map == {"followers": ["follower_1", ...]}``.
Termination is divergence, truncation the time limit (as ``make_env``). Finished
environments are reset by TorchRL's partial reset (``"_reset"`` masks, as in
``env.rollout(..., break_when_any_done=False)`` or a collector); a reset draws a new
scenario from the family. ``env.set_seed(s)`` seeds environment ``e`` with ``s + e * N``
(as the SB3 VecEnv): after it, ``reset()`` gives env ``e`` the episode of
``make_env(...).reset(seed=s + e * N)``, and equal actions give equal observations and
rewards. A step is one call of the compiled core, one ``torch.from_numpy`` of a packed
float32 buffer and one of a packed flag buffer; no Python loop over agents.

Devices: the simulation always runs on the CPU (NumPy and numba); ``device`` only says
where the output tensors are placed (a ``ConfigError`` naming ``device`` where this torch
cannot use it, e.g. ``"cuda"`` on a CPU-only build). On the CPU the two buffers are fresh
at every step: TorchRL's ``rollout`` and its collectors keep every step's tensors (they
stack them later, or write them into their own storage), so a buffer reused in place
would turn every stored step into the last one. On CUDA the buffers are two pairs of
pinned host tensors, preallocated and reused in turn; each step copies its pair to the
device without blocking (a new device tensor, so stored steps stay intact) and a pair is
refilled only once its copy two steps ago has finished.

Rendering: ``env.render()`` (``mode="rgb_array"``, ``env_index`` optional) returns one
environment's picture as the parallel env's ``render()`` draws it; see :meth:`render`.

Tested with TorchRL 0.11.1 / tensordict 0.11.0 (what BenchMARL 1.5.2 allows), 0.14.1 /
0.14.3 and 0.15.0 / 0.15.7.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..core import kernel as kn
from ..errors import FLOAT32_SAFE, ConfigError, check_int
from ..plotting import render_arrays
from .batched import BatchedEnv
from .features import Features
from .options import DEFAULTS
from .parallel import check_kwargs, frame_renderer

GROUP = "followers"
ACTION_KEY = (GROUP, "action")
INFO_KEYS = Features.TERMS
_FLAGS = ("done", "terminated", "truncated")


def _td(source: dict, batch_size, device) -> TensorDict:
    """A TensorDict of tensors whose shapes and device are right by construction, without
    the per-entry checks of ``TensorDict(...)`` (``_new_unsafe``, in tensordict since 0.5;
    the checked constructor where it is missing)."""
    new = getattr(TensorDict, "_new_unsafe", None)
    if new is None:
        return TensorDict(source, batch_size=batch_size, device=device)
    return new(source, batch_size=batch_size, device=device)


class LeaderFollowerTorchRLEnv(EnvBase):
    """``E`` leader-follower environments as one batched TorchRL env; see the module doc.

    Parameters are those of :func:`lfdo_env.make_env` plus ``num_envs`` (E), ``device``
    (where the output tensors are placed; the simulation runs on the CPU), ``seed`` (None:
    fresh entropy until :meth:`set_seed`) and ``seed_offset`` (0: added to every seed that
    ``seed`` or ``set_seed`` gives, so that ``set_seed(s)`` seeds env ``e`` with
    ``s + seed_offset + e * N``; BenchMARL's tasks use it for held-out seeds).
    """

    def __init__(self, scenario=DEFAULTS.scenario, num_envs: int = 8, family=DEFAULTS.family,
                 control: str = DEFAULTS.control, device="cpu", seed: int | None = None,
                 seed_offset: int = 0, **env_options):
        check_kwargs(env_options, ("num_envs", "seed", "device", "seed_offset"))
        device = check_device(device)
        self.seed_offset = check_int("seed_offset", seed_offset, 0)
        self.core = BatchedEnv(scenario, num_envs, family=family, control=control, **env_options)
        c = self.core
        self.options = c.options  # the validated env options (EnvOptions)
        super().__init__(device=device, batch_size=torch.Size([c.E]))
        self.obs_layout = c.obs_layout  # the observation layout's name
        self.obs_names = c.obs_names
        """The names of the last axis of ``("followers", "observation")``, as the parallel
        env's ``obs_names``."""
        self.state_names = c.state_names  # the names of "state"'s entries
        self.n_agents, self.dim, self.num_envs = c.n, c.dim, c.E
        self.agent_names = list(c.agents)
        self.group_map = {GROUP: list(c.agents)}
        self.control, self.family = c.control, c.family
        E, n, od, sd = c.E, c.n, c.obs_dim, c.state_dim
        # Packed float32 buffer layout: obs (E, N, od) | reward (E, N) | terms (3, E, N) |
        # state (E, sd): each piece is a contiguous view of one tensor.
        self._cuts = np.cumsum([0, E * n * od, E * n, 3 * E * n, E * sd])
        self._en = torch.Size([E, n])
        # off the CPU: the packed buffers are staged in page-locked (pinned) host memory,
        # two of each, reused in turn, and copied to the device without blocking (see _pack)
        self._staging = None
        if device.type == "cuda":
            self._staging = [(torch.empty(int(self._cuts[-1]), dtype=torch.float32,
                                          pin_memory=True),
                              torch.empty((3, E, 1 + n), dtype=torch.bool, pin_memory=True),
                              None) for _ in range(2)]
            self._stage = 0
        # the trail that render() draws: environment render_env's (t, x0, x) since its reset
        self._render_env = 0
        self._trail_env = None
        self._trail_len = 0
        self._trail = None
        self._build_specs()
        if seed is not None:
            self.set_seed(seed)

    # -- specs ------------------------------------------------------------------------
    def _build_specs(self) -> None:
        c, dev = self.core, self.device
        E, n, D = c.E, c.n, c.dim
        en = torch.Size([E, n])

        def flags(shape):
            return {k: Categorical(2, torch.Size(shape), dtype=torch.bool, device=dev)
                    for k in ("done", "terminated", "truncated")}

        hi = float(c.act_hi)
        info = Composite({k: Unbounded((E, n, 1), device=dev) for k in INFO_KEYS}, shape=en,
                         device=dev)
        self.full_observation_spec = Composite({
            GROUP: Composite({"observation": Unbounded((E, n, c.obs_dim), device=dev),
                              "info": info}, shape=en, device=dev),
            "state": Unbounded((E, c.state_dim), device=dev),
        }, shape=self.batch_size, device=dev)
        self.full_action_spec = Composite({
            GROUP: Composite({"action": Bounded(-hi, hi, (E, n, D), device=dev)}, shape=en,
                             device=dev),
        }, shape=self.batch_size, device=dev)
        self.full_reward_spec = Composite({
            GROUP: Composite({"reward": Unbounded((E, n, 1), device=dev)}, shape=en, device=dev),
        }, shape=self.batch_size, device=dev)
        self.full_done_spec = Composite({
            **flags((E, 1)), GROUP: Composite(flags((E, n, 1)), shape=en, device=dev),
        }, shape=self.batch_size, device=dev)

    # -- TorchRL hooks ------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.core.seed(int(seed) + self.seed_offset)

    def _reset(self, tensordict=None, **kwargs):
        c = self.core
        mask = None
        if tensordict is not None:
            r = tensordict.get("_reset", None)
            if r is None:
                r = tensordict.get((GROUP, "_reset"), None)
            if r is not None:
                mask = r.reshape(c.E, -1).any(-1).cpu().numpy()
        envs = range(c.E) if mask is None or mask.all() else np.flatnonzero(mask)
        c.reset_envs(envs)
        self._record(restart=envs)
        return self._pack(reward=False, done=None)

    def _step(self, tensordict):
        c = self.core
        action = tensordict.get(ACTION_KEY)
        if action is None:
            raise ConfigError(f"{ACTION_KEY}: missing from the input tensordict")
        _, _, terminated, truncated = c.step(action.detach().cpu().numpy(), name=str(ACTION_KEY))
        self._record()
        return self._pack(reward=True, done=(terminated, truncated))

    # -- numpy -> torch, once --------------------------------------------------------------
    def _pack(self, reward: bool, done):
        """The step's (or reset's) output TensorDict, from the core's reused NumPy buffers.

        Each call fills a *fresh* float32 buffer and a fresh flag buffer (never reused:
        ``rollout`` and collectors keep the tensors of every step until they stack them,
        so a reused buffer would alias all steps to the last one) and wraps views of them
        with ``torch.from_numpy`` (no copy). The TensorDicts are built without TorchRL's
        per-entry validation (shapes and dtypes are right by construction, checked by
        ``check_env_specs`` in the tests)."""
        c = self.core
        f = c.feats
        E, n = c.E, c.n
        k = self._cuts
        staged = None
        if self._staging is not None:
            # reuse the pinned pair of two steps ago once its copy to the device is done
            staged = self._staging[self._stage]
            if staged[2] is not None:
                staged[2].synchronize()
            buf, flags = staged[0].numpy(), staged[1].numpy()
        else:
            buf = np.empty(k[-1], np.float32)
            flags = np.empty((3, E, 1 + n), dtype=bool)
        v = self._views(buf)
        v["observation"][...] = f.obs  # float64 -> float32 in the copy
        if reward:
            v["reward"][...] = f.rew
            v["terms"][...] = f.terms.transpose(1, 0, 2)
        else:  # no step taken: no reward terms
            buf[k[1]:k[3]] = 0.0
        st = v["state"]
        with np.errstate(over="ignore", invalid="ignore"):
            st[...] = f.state()
        # beyond +-FLOAT32_SAFE (or NaN, where max/min compare False): BatchedEnv.state's
        # clipped copy, rarely (a diverged env); two reductions, no temporary, otherwise
        if not (st.max() <= FLOAT32_SAFE and st.min() >= -FLOAT32_SAFE):
            st[...] = c.state()
        # flags: done, terminated, truncated; column 0 the root, 1.. the followers
        if done is None:
            flags.fill(False)
        else:
            terminated, truncated = done
            np.logical_or(terminated, truncated, out=flags[0, :, 0])
            flags[1, :, 0] = terminated
            flags[2, :, 0] = truncated
            flags[:, :, 1:] = flags[:, :, :1]
        if staged is not None:
            t = staged[0].to(self.device, non_blocking=True)
            fl = staged[1].to(self.device, non_blocking=True)
            event = torch.cuda.Event()
            event.record()
            self._staging[self._stage] = (staged[0], staged[1], event)
            self._stage ^= 1
        else:
            t = torch.from_numpy(buf)
            fl = torch.from_numpy(flags)
            if self.device.type != "cpu":  # another accelerator: a plain copy
                t, fl = t.to(self.device), fl.to(self.device)
        dev, en = self.device, self._en
        terms = t[k[2]:k[3]].view(3, E, n, 1)
        info = _td({name: terms[j] for j, name in enumerate(INFO_KEYS)}, en, dev)
        group = {"observation": t[k[0]:k[1]].view(E, n, c.obs_dim), "info": info}
        if reward:
            group["reward"] = t[k[1]:k[2]].view(E, n, 1)
        agents = fl[:, :, 1:].unsqueeze(-1)
        root = fl[:, :, :1]
        for j, name in enumerate(_FLAGS):
            group[name] = agents[j]
        out = {name: root[j] for j, name in enumerate(_FLAGS)}
        out[GROUP] = _td(group, en, dev)
        out["state"] = t[k[3]:k[4]].view(E, c.state_dim)
        return _td(out, self.batch_size, dev)

    def _views(self, buf):
        """Named NumPy views of one packed float32 buffer (see ``_cuts``)."""
        c, k = self.core, self._cuts
        E, n = c.E, c.n
        return {"observation": buf[k[0]:k[1]].reshape(E, n, c.obs_dim),
                "reward": buf[k[1]:k[2]].reshape(E, n),
                "terms": buf[k[2]:k[3]].reshape(3, E, n),
                "state": buf[k[3]:k[4]].reshape(E, c.state_dim)}

    # -- rendering ------------------------------------------------------------------------
    def _record(self, restart=None) -> None:
        """Append environment ``render_env``'s (t, x0, x) to the trail (a preallocated
        array that doubles when full); ``restart``: the environments just reset (the trail
        starts again when ``render_env`` is among them, or when ``render_env`` changed)."""
        e = self.render_env
        b = self.core.batch
        if self._trail_env != e or (restart is not None and e in restart):
            if self._trail is None:
                cap = int(self.core.base_scenario.n_steps) + 1
                self._trail = (np.empty(cap), np.empty((cap, self.dim)),
                               np.empty((cap, self.n_agents, self.dim)))
            self._trail_env, self._trail_len = e, 0
        t, x0, x = self._trail
        j = self._trail_len
        if j == len(t):  # a longer episode than the base scenario's (set_scenario)
            self._trail = t, x0, x = (np.resize(t, 2 * j), np.resize(x0, (2 * j,) + x0.shape[1:]),
                                      np.resize(x, (2 * j,) + x.shape[1:]))
        t[j] = b.t[e]
        x0[j] = b.block("x0")[e]
        x[j] = b.block("x")[e]
        self._trail_len = j + 1

    @property
    def render_env(self) -> int:
        """The environment whose trail is recorded and drawn by :meth:`render` (0)."""
        return self._render_env

    @render_env.setter
    def render_env(self, e) -> None:
        self._render_env = check_int("render_env", e, 0, self.num_envs - 1)

    def render(self, mode: str = "rgb_array", env_index: int | None = None, **kwargs):
        """An RGB array ``(320, 480, 3)`` uint8 of one environment's episode so far, drawn
        as ``make_env(..., render_mode="rgb_array").render()`` draws it (NumPy raster,
        about 1 ms a frame).

        The environment is ``env_index`` (default: the attribute ``render_env``, 0 unless
        set). Trails are recorded for ``render_env`` only (a copy of its positions at every
        step and reset); naming another ``env_index`` makes it ``render_env``, so its trail
        starts at that frame. ``mode`` must be ``"rgb_array"`` (TorchRL's
        ``PixelRenderTransform`` and BenchMARL pass it); other keyword arguments are
        ignored (``VmasEnv.render``'s options)."""
        if mode != "rgb_array":
            raise ConfigError(f"mode: render takes 'rgb_array' only, got {mode!r}")
        if env_index is not None:
            env_index = check_int("env_index", env_index, 0, self.num_envs - 1)
            if env_index != self.render_env:
                self.render_env = env_index
        if self._trail_env != self.render_env:
            self._record()  # a new render_env: its trail starts now
        j = self._trail_len
        t, x0, x = self._trail
        return render_arrays(t[:j], x0[:j], x[:j], self.core.scenarios[self._trail_env],
                             frame_renderer())

    # -- conveniences -------------------------------------------------------------------
    def reference_action(self) -> torch.Tensor:
        """Actions ``[E, N, dim]`` that follow the paper's controller: zeros in residual
        mode, the reference input at the current time (clipped) in direct mode."""
        c = self.core
        if self.control == "residual":
            return torch.zeros((c.E, c.n, c.dim), device=self.device)
        u = np.clip(c.batch.out[:, kn.OUT_UREF], -c.act_hi, c.act_hi).astype(np.float32)
        return torch.from_numpy(u).to(self.device)

    @property
    def scenarios(self) -> list:
        return self.core.scenarios

    def close(self, *args, **kwargs) -> None:
        self.core.close()
        try:
            super().close(*args, **kwargs)
        except TypeError:  # older TorchRL: close() takes no arguments
            super().close()

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(num_envs={self.num_envs}, followers={self.n_agents}, "
                f"control={self.control!r}, family={getattr(self.family, 'name', None)!r}, "
                f"device={self.device})")


def check_device(device) -> torch.device:
    """``device`` as a ``torch.device`` the tensors can be placed on: a ConfigError naming
    ``device`` for what torch cannot parse and for CUDA (or MPS) where this torch has none
    (TorchRL would raise a bare ``AssertionError`` later)."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ConfigError(f"device: not a torch device: {device!r} ({exc})") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device: {device!r} needs CUDA, which this torch "
                              f"({torch.__version__}) cannot use here; the simulation runs on "
                              "the CPU anyway, device only places the output tensors: use "
                              "'cpu'")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"device: {device!r}: this machine has "
                              f"{torch.cuda.device_count()} CUDA device(s)")
    elif dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise ConfigError(f"device: {device!r} needs MPS, which this torch cannot use here "
                              "(the simulation runs on the CPU; use 'cpu')")
    return dev


def make_torchrl_env(scenario=DEFAULTS.scenario, num_envs: int = 8, family=DEFAULTS.family,
                     control: str = DEFAULTS.control, device="cpu", seed: int | None = None,
                     seed_offset: int = 0,
                     **env_options) -> LeaderFollowerTorchRLEnv:
    """A batched TorchRL env of ``num_envs`` leader-follower systems (``batch_size [E]``,
    agent group ``"followers"``); options as :func:`lfdo_env.make_env`.

    >>> env = make_torchrl_env("paper", num_envs=4, family="train", seed=0)
    >>> env.rollout(10)["next", "followers", "reward"].shape
    torch.Size([4, 10, 5, 1])
    """
    return LeaderFollowerTorchRLEnv(scenario, num_envs=num_envs, family=family, control=control,
                                    device=device, seed=seed, seed_offset=seed_offset,
                                    **env_options)


__all__ = ["LeaderFollowerTorchRLEnv", "make_torchrl_env", "GROUP"]
