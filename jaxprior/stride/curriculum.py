"""STRIDE's continual curriculum and its two baselines (thesis ch. 4: Alg. 4.1, §4.4.2, §4.5-4.6, Fig. 4.5-4.6).

:func:`run_curriculum` trains one method on a sequence of behaviours (§4.5.1), one PPO + AMP run per
behaviour (Table 4.1 hyper-parameters in the ``paper`` preset), and records what Fig. 4.5, Fig. 4.6 and
§4.6.3 report:

* ``stride``: :class:`~jaxprior.stride.policy.StridePolicy` ``(k)`` for behaviour ``k``; from the second
  behaviour on it starts from the previous behaviour's trained params after
  :meth:`~jaxprior.stride.policy.StridePolicy.grow` (earlier slices and decoders frozen, §4.4.2) and its
  observation normaliser;
* ``amp_scratch``: AMP (Peng et al. 2021), a fresh MLP Gaussian policy per behaviour (Fig. 4.5a-b baseline);
* ``finetune``: one continuous-latent (plain MLP) policy carried over from behaviour to behaviour and
  fine-tuned on each (the "no discrete skills" ablation; it shows forgetting).

Per behaviour: a reference sampler from that behaviour's clip (:mod:`jaxprior.stride.motion.amp_obs`), PPO with
:class:`~jaxprior.stride.amp.AMPHook`, trained until the success threshold or the cap, in segments of
``ppo.updates_per_chunk`` iterations through :func:`jaxprior.core.driver.run_ppo` (its checkpoints,
NaN guard, metrics and resume); then a policy checkpoint (``policy/``: params + observation normaliser,
the one :mod:`jaxprior.stride.surgery` edits) and the discriminator (``disc/``), and a re-evaluation of
every earlier behaviour (forgetting table). For ``stride`` the earlier slots (encoders, composer,
decoders D_j, critic) and codebook slices are compared leaf by leaf with their state when their own
behaviour finished; the result is stored as ``frozen_check`` and must read ``ok``.

Success threshold and epochs
----------------------------
The thesis reports "epochs to the success threshold" (Fig. 4.4-4.5) without giving the threshold. Here a
behaviour succeeds at the first PPO iteration at which the mean over the last ``success_window``
iterations of the rollout's per-step style reward (``amp/style_reward``, the AMP reward of the hook) is at
least ``style_threshold`` *and* that of the per-step task reward (``amp/task_reward``, the env reward) is at
least ``task_threshold`` *and*, when ``survival_threshold > 0``, that of ``episode_length`` (each world's
last finished episode, PPO's metric) is at least ``survival_threshold × ppo.episode_length`` (ours: the
only one of the three that small CPU budgets move measurably, see ``experiments/stride.py``).
One "epoch" is one PPO iteration of ``H × N_env`` transitions, as Table 4.1 reads
("each PPO epoch processes H × N_env = 4096 transitions"); the cap is ``max_updates`` (Table 4.1: 2500).
A behaviour that does not reach the threshold by the cap is recorded with ``reached = False`` and
``epochs_to_threshold = max_updates`` (a censored value; the speed-up table marks it).

Curriculum orders
-----------------
Order 1 (root Run) is §4.5.1's list. For Order 2 (root Walk) the thesis gives only fragments (§4.6.1.1:
Run comes right after Walk, then the low-stance gaits Crouch and Stoop, then the stylised walks); we read
it as ``Walk, Run, Crouch-Walk, Stoop-Walk, Jaunty-Walk, Stomp-Walk, Limp-Walk, Joyful-Walk``.

Deviations and choices (none is fixed by the thesis)
---------------------------------------------------
* The discriminator is new for every behaviour (one style per behaviour); every method uses the same AMP
  settings. Re-evaluating behaviour ``j`` scores style with behaviour ``j``'s own discriminator.
* The re-evaluation runs the deterministic policy (the distribution's mode) for ``eval_steps`` steps in
  ``eval_envs`` worlds (with auto-reset) and reports the mean per-step style and task rewards.
* STRIDE behaviour ``j`` is re-evaluated with its own observation normaliser (saved when it finished):
  its slot saw inputs normalised by those statistics. The fine-tuned MLP has one normaliser, the current.
* Compile economy: the two baselines use the same MLP network, so they share one compiled PPO (per env
  object): the behaviour's reference sampler is part of the AMP hook *state* and is swapped in the
  initial state; STRIDE needs one program per behaviour because ``k`` is static in ``StridePolicy``.
* ``ppo.total_env_steps`` is replaced by ``max_updates × batch`` and the StrideConfig's frame/goal/action
  sizes by the env's (:meth:`stride_sizes`).
* ``env='toy'`` is :class:`StyleToyEnv`, a pure-JAX stand-in with the humanoid's observation layout and an
  ``amp_obs`` info, for tests and quick checks (not a thesis experiment).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
import time
from typing import Literal, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxprior.core import config as cfglib
from jaxprior.core.config import field
from jaxprior.core import rl
from jaxprior.core.checkpoint import Checkpointer
from jaxprior.core.reporting import progress, read_metrics
from jaxprior.core.ppo import PPOConfig, make_train
from jaxprior.core.driver import run_ppo
from jaxprior.core.env import EnvState, vec_reset, vec_step
from jaxprior.stride import analysis
from jaxprior.stride.motion import motions as M
from jaxprior.stride.amp import AMPConfig, AMPHook
from jaxprior.stride.motion.amp_obs import ReferenceSampler
from jaxprior.stride.policy import StrideConfig, StridePolicy, codebook_from_params
from jaxprior.stride.task_env import TaskEnvConfig

__all__ = [
    "ORDER_1",
    "ORDER_2",
    "METHODS",
    "CurriculumConfig",
    "StyleToyEnv",
    "toy_reference",
    "run_curriculum",
    "run_experiment",
    "frozen_check",
    "success_step",
    "training_curves",
    "CURVE_KEYS",
    "POLICY_KIND",
]

#: §4.5.1, root Run (= :data:`jaxprior.stride.motion.motions.BEHAVIOURS`).
ORDER_1: tuple[str, ...] = tuple(M.BEHAVIOURS)
#: Our reading of §4.6.1.1's Order 2 (root Walk); see the module docstring.
ORDER_2: tuple[str, ...] = (
    "Walk", "Run", "Crouch-Walk", "Stoop-Walk", "Jaunty-Walk", "Stomp-Walk", "Limp-Walk", "Joyful-Walk",
)
METHODS: tuple[str, ...] = ("stride", "amp_scratch", "finetune")
#: ``metadata["kind"]`` of a policy checkpoint written by :func:`run_curriculum`.
POLICY_KIND = "jaxprior-stride-policy/1"


def _default_stride() -> StrideConfig:
    # Sizes are the humanoid's (244-d frames, heading goal, 17 actions); run_curriculum takes them from the env.
    return StrideConfig(frame_size=244, goal_size=3, action_size=17)


@dataclasses.dataclass(frozen=True)
class CurriculumConfig:
    """One continual curriculum of STRIDE and its baselines (defaults: CPU-sized; presets in experiments/stride.py)."""

    behaviours: tuple[str, ...] = field(ORDER_1, doc="Behaviour order (§4.5.1 Order 1, root Run; ORDER_2: root Walk).")
    methods: tuple[str, ...] = field(METHODS, doc="Methods run_experiment trains: stride, amp_scratch, finetune.")
    seed: int = field(0, doc="PRNG seed; behaviour i of every method uses seed + 1000 i.")
    env: Literal["humanoid", "toy"] = field("humanoid", doc="Brax MJX humanoid task env, or the pure-JAX StyleToyEnv.")
    style_threshold: float = field(
        0.6, doc="Success: mean per-step style reward (AMP hook, before w_style) over success_window >= this, after min_updates (ours)."
    )
    task_threshold: float = field(
        0.5, doc="Success: mean per-step task (env) reward over success_window >= this (ours; heading reward in [0, 1])."
    )
    survival_threshold: float = field(
        0.0,
        doc="Success also needs the trailing mean episode_length >= this fraction of ppo.episode_length (0: off; ours).",
        low=0.0, high=1.0,
    )
    success_window: int = field(5, doc="PPO iterations averaged for the success test.", low=1)
    min_updates: int = field(
        10,
        doc="No success before this iteration: an untrained BCE discriminator pays >= log 2 ≈ 0.69 on average "
        "(far more on inputs outside the reference statistics; ours).",
        low=0,
    )
    max_updates: int = field(2500, doc="Cap in PPO iterations ('epochs') per behaviour (Table 4.1: 2500).", low=1)
    eval_envs: int = field(16, doc="Worlds of each re-evaluation.", low=1)
    eval_steps: int = field(200, doc="Env steps of each re-evaluation (deterministic policy, auto-reset).", low=1)
    trace_steps: int = field(200, doc="Steps of the skill trace written for the last behaviour (§4.6.3).", low=1)
    clip_seconds: float = field(2.0, doc="Length of each behaviour's reference clip, s (thesis: 1-3 s clips).", low=0.1)
    keep_checkpoints: int = field(2, doc="Training checkpoints kept per behaviour run.", low=1)
    ppo: PPOConfig = field(factory=PPOConfig, doc="PPO hyper-parameters (total_env_steps is set from max_updates).")
    amp: AMPConfig = field(factory=AMPConfig, doc="AMP discriminator / style reward.")
    stride: StrideConfig = field(factory=_default_stride, doc="STRIDE network (frame/goal/action sizes come from the env).")
    task_env: TaskEnvConfig = field(factory=TaskEnvConfig, doc="Humanoid task env (env='humanoid').")
    toy_window: int = field(4, doc="StyleToyEnv: frames in the observation window (env='toy').", low=1)

    def __post_init__(self):
        cfglib.validate(self)
        if not self.behaviours:
            raise cfglib.ConfigError("CurriculumConfig.behaviours: expected at least one behaviour, got ()")
        names = [M.canonical_behaviour(b) for b in self.behaviours]
        if len(set(names)) != len(names):
            raise cfglib.ConfigError(f"CurriculumConfig.behaviours: behaviours must be distinct, got {self.behaviours}")
        for m in self.methods:
            if m not in METHODS:
                raise cfglib.ConfigError(f"CurriculumConfig.methods: expected items of {METHODS}, got {m!r}")
        if len(self.behaviours) > self.stride.max_behaviours:
            raise cfglib.ConfigError(
                f"CurriculumConfig: {len(self.behaviours)} behaviours need stride.max_behaviours >= "
                f"{len(self.behaviours)}, got {self.stride.max_behaviours}"
            )
        if self.env == "humanoid" and self.stride.window_frames != self.task_env.window_frames:
            raise cfglib.ConfigError(
                f"CurriculumConfig: stride.window_frames={self.stride.window_frames} must equal "
                f"task_env.window_frames={self.task_env.window_frames}"
            )

    @property
    def batch_size(self) -> int:
        return self.ppo.num_envs * self.ppo.rollout_length


# ----------------------------------------------------------------------------------------------------
# A toy env with the humanoid's observation layout and an AMP window (tests, smoke runs)
# ----------------------------------------------------------------------------------------------------

_TOY_SPEED = {b: s for b, s in zip(ORDER_1, (1.0, 0.6, 0.5, 0.4, 0.3, 0.45, 0.7, 0.5))}
_TOY_POSTURE = {b: z for b, z in zip(ORDER_1, (0.0, 0.3, -0.2, -0.6, 0.2, -0.4, 0.5, 0.0))}


class StyleToyEnv:
    """A point mass with a posture coordinate: the smallest env with STRIDE's inputs and an AMP window.

    State: planar velocity ``v`` and posture ``z``. Action ``a ∈ [-1, 1]^3``: ``v ← 0.5 v + 0.5 a_xy``,
    ``z ← 0.5 z + 0.5 a_z``. Frame ``X_t = [v_x, v_y, z]``; goal ``g = [cos θ*, sin θ*, v*]`` (a heading task,
    drawn at reset); ``obs = [X_{t-n..t}, g]`` like :class:`~jaxprior.stride.task_env.HumanoidTaskEnv`.
    Task reward ``exp(-4 (v* - d*·v)²)``; no termination. Style features per frame ``[|v|, z]``, and
    ``info["amp_obs"]`` is the window of the last ``amp_frames`` of them (oldest first). A behaviour's
    reference (:func:`toy_reference`) holds windows at that behaviour's speed and posture.
    """

    discrete = False
    frame_size = 3
    goal_size = 3
    action_size = 3

    def __init__(self, window_frames: int = 4, amp_frames: int = 2):
        self.window_frames = int(window_frames)
        self.amp_frames = int(amp_frames)
        self.observation_size = self.window_frames * self.frame_size + self.goal_size
        self.amp_observation_size = 2 * self.amp_frames

    def stride_sizes(self) -> dict:
        return dict(frame_size=3, goal_size=3, action_size=3, window_frames=self.window_frames)

    def _obs(self, window, goal):
        return jnp.concatenate([window.reshape(-1), goal])

    def reset(self, key: jax.Array) -> EnvState:
        k_dir, k_speed = jax.random.split(key)
        ang = jax.random.uniform(k_dir, (), minval=-math.pi, maxval=math.pi)
        speed = jax.random.uniform(k_speed, (), minval=0.3, maxval=1.0)
        goal = jnp.stack([jnp.cos(ang), jnp.sin(ang), speed])
        window = jnp.zeros((self.window_frames, 3))
        amp = jnp.zeros((self.amp_frames, 2))
        inner = {"v": jnp.zeros((2,)), "z": jnp.zeros(()), "goal": goal, "window": window, "amp": amp}
        return EnvState(inner=inner, obs=self._obs(window, goal), reward=jnp.zeros(()), terminated=jnp.zeros(()),
                        info={"amp_obs": amp.reshape(-1)})

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        s = state.inner
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        v = 0.5 * s["v"] + 0.5 * a[:2]
        z = 0.5 * s["z"] + 0.5 * a[2]
        window = jnp.concatenate([s["window"][1:], jnp.concatenate([v, z[None]])[None]], axis=0)
        amp = jnp.concatenate([s["amp"][1:], jnp.stack([jnp.linalg.norm(v), z])[None]], axis=0)
        goal = s["goal"]
        r = jnp.exp(-4.0 * (goal[2] - jnp.dot(goal[:2], v)) ** 2)
        inner = {"v": v, "z": z, "goal": goal, "window": window, "amp": amp}
        return EnvState(inner=inner, obs=self._obs(window, goal), reward=r.astype(jnp.float32),
                        terminated=jnp.zeros(()), info={"amp_obs": amp.reshape(-1)})


def toy_reference(behaviour: str, amp_frames: int = 2, num_windows: int = 256, seed: int = 0) -> ReferenceSampler:
    """Reference windows of :class:`StyleToyEnv` for a behaviour: speed and posture near its own values."""
    name = M.canonical_behaviour(behaviour)
    rng = np.random.default_rng(seed + ORDER_1.index(name))
    speed = _TOY_SPEED[name] + 0.02 * rng.standard_normal((num_windows, amp_frames))
    posture = _TOY_POSTURE[name] + 0.02 * rng.standard_normal((num_windows, amp_frames))
    windows = np.stack([speed, posture], axis=-1).reshape(num_windows, 2 * amp_frames)
    return ReferenceSampler(
        windows=jnp.asarray(windows, jnp.float32),
        clip_start=jnp.zeros((1,), jnp.int32),
        clip_count=jnp.full((1,), num_windows, jnp.int32),
        n=amp_frames,
        names=(name,),
    )


# ----------------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------------


def success_step(rows: Sequence[dict], cfg: CurriculumConfig) -> Optional[int]:
    """First PPO iteration (``row['step']``) at which the trailing ``success_window`` means of
    ``amp/style_reward`` and ``amp/task_reward`` both reach their thresholds (and, with
    ``survival_threshold > 0``, that of ``episode_length`` reaches ``survival_threshold ×
    ppo.episode_length``); ``None`` if none does. A missing metric counts as NaN (never succeeds)."""
    w = cfg.success_window
    style = np.asarray([r.get("amp/style_reward", np.nan) for r in rows], np.float64)
    task = np.asarray([r.get("amp/task_reward", np.nan) for r in rows], np.float64)
    length = np.asarray([r.get("episode_length", np.nan) for r in rows], np.float64)
    min_length = cfg.survival_threshold * cfg.ppo.episode_length
    for t in range(w - 1, len(rows)):
        if int(rows[t]["step"]) < cfg.min_updates:
            continue
        win = slice(t - w + 1, t + 1)
        s, k = np.mean(style[win]), np.mean(task[win])
        alive = cfg.survival_threshold <= 0 or np.mean(length[win]) >= min_length
        if s >= cfg.style_threshold and k >= cfg.task_threshold and alive:
            return int(rows[t]["step"])
    return None


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def _tree_equal(a, b) -> bool:
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    if ta != tb:
        return False
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def frozen_check(params: dict, snapshots: Sequence[dict], config: StrideConfig) -> dict:
    """Compare the frozen parts of STRIDE ``params`` with ``snapshots[j]`` (params when behaviour ``j+1``
    finished), for every ``j < len(snapshots)``: slot ``j`` (encoders, composer, decoder D_{j+1}, critic)
    and the codebook rows of slice ``j`` (codes, EMA statistics, slice ids, enabled flags; the cumulative
    ``usage`` counter keeps counting by design). Returns ``{"ok", "checked", "mismatches"}``."""
    checked, bad = [], []
    cb = codebook_from_params(params["codebook"], config)
    for j, snap in enumerate(snapshots):
        name = f"slot_{j}"
        checked.append(name)
        if not _tree_equal(params["slots"][name], snap["slots"][name]):
            bad.append(name)
        old = codebook_from_params(snap["codebook"], config)
        rows = np.asarray(old.slice_id) == j
        for fld in ("codes", "ema_count", "ema_sum", "slice_id", "enabled"):
            checked.append(f"codebook/slice_{j}/{fld}")
            if not np.array_equal(np.asarray(getattr(cb, fld))[rows], np.asarray(getattr(old, fld))[rows]):
                bad.append(f"codebook/slice_{j}/{fld}")
    return {"ok": not bad, "checked": checked, "mismatches": bad}


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _write_json(path: pathlib.Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=_json_default) + "\n")
    tmp.replace(path)


# ----------------------------------------------------------------------------------------------------
# The runner
# ----------------------------------------------------------------------------------------------------


class _Setup:
    """Envs, references, PPO objects and compiled evaluators shared by the methods of one experiment."""

    def __init__(self, cfg: CurriculumConfig):
        self.cfg = cfg
        self._envs: dict = {}
        self._refs: dict = {}
        self._ppo: dict = {}
        self._init: dict = {}
        self._eval: dict = {}
        env0 = self.env(cfg.behaviours[0])
        self.stride_config = dataclasses.replace(cfg.stride, **env0.stride_sizes())
        self.ppo_config = dataclasses.replace(cfg.ppo, total_env_steps=cfg.max_updates * cfg.batch_size)

    def env(self, behaviour: str):
        c = self.cfg
        if c.env == "toy":
            key = "toy"
            if key not in self._envs:
                self._envs[key] = StyleToyEnv(c.toy_window, c.task_env.amp_frames)
            return self._envs[key]
        from jaxprior.stride.task_env import make_task_env

        # Without reference-state init all behaviours share one env (one compile for the baselines).
        key = behaviour if c.task_env.reference_init_prob > 0 else "shared"
        if key not in self._envs:
            self._envs[key] = make_task_env(c.task_env, clip_seconds=c.clip_seconds, behaviours=[behaviour])
        return self._envs[key]

    def reference(self, behaviour: str) -> ReferenceSampler:
        if behaviour not in self._refs:
            c = self.cfg
            if c.env == "toy":
                self._refs[behaviour] = toy_reference(behaviour, c.task_env.amp_frames, seed=c.seed)
            else:
                from jaxprior.envs import humanoid as H
                from jaxprior.stride.motion import amp_obs

                clip = M.generate(behaviour, c.clip_seconds, H.CONTROL_FPS)
                self._refs[behaviour] = amp_obs.reference_sampler([clip], n=c.task_env.amp_frames)
            # One static name for every behaviour: the sampler's names are pytree aux data, so distinct
            # names would make jit retrace the shared baseline PPO and evaluators per behaviour (same shapes).
            self._refs[behaviour] = self._refs[behaviour].replace(names=("reference",))
        return self._refs[behaviour]

    def hook(self, behaviour: str) -> AMPHook:
        return AMPHook(self.reference(behaviour), self.cfg.amp)

    def ppo(self, method: str, index: int, behaviour: str):
        env = self.env(behaviour)
        if method == "stride":
            key = ("stride", index, id(env))
            network = StridePolicy(self.stride_config, index + 1)
        else:  # both baselines: the default MLP ActorCritic, one compiled PPO per env
            key = ("mlp", id(env))
            network = None
        if key not in self._ppo:
            self._ppo[key] = make_train(self.ppo_config, env, hooks=[self.hook(behaviour)], network=network)
        return self._ppo[key]

    def init_state(self, ppo, key):
        if id(ppo) not in self._init:
            self._init[id(ppo)] = jax.jit(ppo.init)
        return self._init[id(ppo)](key)

    def evaluate(self, ppo, network, env, params, stats, hook_state, key) -> tuple[dict, jax.Array]:
        """Mean per-step task and style rewards of the deterministic policy, and the normalised obs seen."""
        c = self.cfg
        ck = (network if isinstance(network, StridePolicy) else id(network), id(env))
        fn = self._eval.get(ck)
        if fn is None:
            hook = AMPHook(hook_state.reference, c.amp)
            n, steps, norm = c.eval_envs, c.eval_steps, self.ppo_config.normalize_obs
            ep_len = self.ppo_config.episode_length

            def run(params, stats, hook_state, key):
                k_env, k_run = jax.random.split(key)
                worlds = vec_reset(env, k_env, n)

                def body(worlds, _):
                    obs = rl.normalize(stats, worlds.obs) if norm else worlds.obs
                    out = network.apply(params, obs)
                    worlds, so = vec_step(env, worlds, out.dist.postprocess(out.dist.mode()), episode_length=ep_len)
                    style = hook.style_reward(hook_state, so.info[c.amp.obs_key])
                    return worlds, (so.reward, style, obs)

                _, (r, s, obs) = jax.lax.scan(body, worlds, None, length=steps)
                return {"task": jnp.mean(r), "style": jnp.mean(s)}, obs

            fn = jax.jit(run)
            self._eval[ck] = fn
        out, obs = fn(params, stats, hook_state, key)
        return {k: float(v) for k, v in jax.device_get(out).items()}, obs


def _policy_target(setup: _Setup, method: str, index: int, ppo):
    obs_size = ppo.env.observation_size
    if method == "stride":
        net = StridePolicy(setup.stride_config, index + 1)
    else:
        net = ppo.network
    params = jax.eval_shape(lambda k: net.init(k, obs_size), jax.random.PRNGKey(0))
    return {"params": params, "obs_stats": jax.eval_shape(lambda: rl.running_stats_init((obs_size,)))}


def _load_finished(setup: _Setup, method: str, index: int, behaviour: str, bdir: pathlib.Path):
    ppo = setup.ppo(method, index, behaviour)
    with Checkpointer(bdir / "policy", create=False) as ck:
        pol, _ = ck.restore(_policy_target(setup, method, index, ppo))
    hook = setup.hook(behaviour)
    target = jax.eval_shape(lambda k: hook.init(k, ppo.env), jax.random.PRNGKey(0))
    with Checkpointer(bdir / "disc", create=False) as ck:
        disc, _ = ck.restore(target)
    return pol, disc


def run_curriculum(
    cfg: CurriculumConfig,
    out_dir,
    method: str = "stride",
    *,
    resume: bool = False,
    show_progress: bool = True,
    _setup: Optional[_Setup] = None,
) -> dict:
    """Train ``method`` on ``cfg.behaviours`` in order; outputs under ``out_dir/<method>/``.

    Layout: ``<NN>_<behaviour>/`` holds run_ppo's ``metrics.jsonl``, ``checkpoints/``, the final
    ``policy/`` (params + obs normaliser; metadata ``kind = POLICY_KIND``, the StrideConfig, behaviour
    names) and ``disc/`` checkpoints, ``usage.json`` (codebook usage snapshots, stride) and
    ``result.json`` (written last: the behaviour is finished). ``results.json`` sums up the method.

    ``resume=True`` continues after the last finished behaviour and inside an unfinished one from its
    newest checkpoint; without it an ``out_dir/<method>`` holding results is refused.

    Returns ``{"method", "behaviours": [per-behaviour result], "forgetting": [rows], "weights": [...],
    "traces": [...], "usage": {...}}`` (weights/traces/usage for stride only).
    """
    if method not in METHODS:
        raise ValueError(f"run_curriculum: method must be one of {METHODS}, got {method!r}")
    setup = _setup or _Setup(cfg)
    root = pathlib.Path(out_dir) / method
    if root.exists() and any(root.iterdir()) and not resume:
        raise FileExistsError(f"{root} already holds a curriculum run; pass resume=True (--resume) or another out dir")
    root.mkdir(parents=True, exist_ok=True)
    names = [M.canonical_behaviour(b) for b in cfg.behaviours]
    cd = {"curriculum": cfglib.to_dict(cfg), "method": method}
    results, forgetting, weights, traces = [], [], [], []
    usage_steps, usage_rows = [], []
    snapshots: list[dict] = []  # stride: params after each behaviour
    finals: list[dict] = []  # per behaviour: {"params", "obs_stats", "disc"}
    prev = None
    global_updates = 0
    bar = progress(len(names) * cfg.max_updates, desc=f"{method}", unit="update", disable=None if show_progress else True)
    try:
        for i, name in enumerate(names):
            bdir = root / f"{i + 1:02d}_{_slug(name)}"
            env = setup.env(name)
            ppo = setup.ppo(method, i, name)
            hook = setup.hook(name)
            seed = cfg.seed + 1000 * i
            if (bdir / "result.json").exists():  # finished earlier: reload and move on
                res = json.loads((bdir / "result.json").read_text())
                pol, disc = _load_finished(setup, method, i, name, bdir)
                if (bdir / "usage.json").exists():
                    u = json.loads((bdir / "usage.json").read_text())
                    usage_steps += u["steps"]
                    usage_rows += u["usage"]
                results.append(res)
                forgetting += res["forgetting"]
                if method == "stride":
                    snapshots.append(pol["params"])
                    weights.append(np.asarray(res["mean_weights"])[None])
                finals.append({**pol, "disc": disc})
                prev = pol
                global_updates += res["updates"]
                bar.update(cfg.max_updates)
                continue

            t0 = time.perf_counter()
            ckdir = bdir / "checkpoints"
            has_ckpt = ckdir.is_dir() and any(p.name.isdigit() for p in ckdir.iterdir())
            initial = None
            if not has_ckpt:
                key = jax.random.PRNGKey(seed)
                state = setup.init_state(ppo, key)
                k_hook, k_grow = jax.random.split(jax.random.fold_in(key, 7))
                state = state.replace(hook_states=(hook.init(k_hook, env),))
                if prev is not None and method in ("stride", "finetune"):
                    params = prev["params"]
                    if method == "stride":
                        obs = rl.normalize(prev["obs_stats"], state.worlds.obs)
                        params = StridePolicy(setup.stride_config, i).grow(params, k_grow, obs)
                    state = state.replace(params=params, obs_stats=prev["obs_stats"],
                                          opt_state=ppo.optimizer.init(params))
                initial = state
            done = 0
            if has_ckpt:
                with Checkpointer(ckdir) as ck:
                    done = int(ck.latest_step() or 0)
                bar.update(done)
            reached = None
            u_steps, u_rows = [], []
            if (bdir / "usage_partial.json").exists() and has_ckpt:
                u = json.loads((bdir / "usage_partial.json").read_text())
                u_steps, u_rows = u["steps"], u["usage"]
            seg = ppo.config.updates_per_chunk
            while True:
                summary = run_ppo(
                    ppo, run_dir=bdir, seed=seed, config_dict={**cd, "behaviour": name, "index": i},
                    resume=has_ckpt, keep_checkpoints=cfg.keep_checkpoints, show_progress=False, evaluate=False,
                    stop_after_updates=done + seg, initial_state=None if has_ckpt else initial,
                )
                has_ckpt = True
                step_now = summary["updates"]
                bar.update(step_now - done)
                done = step_now
                state = summary["state"]
                if method == "stride":
                    u_steps.append(global_updates + done)
                    u_rows.append(np.asarray(state.params["codebook"]["usage"]).tolist())
                    _write_json(bdir / "usage_partial.json", {"steps": u_steps, "usage": u_rows})
                rows = read_metrics(bdir / "metrics.jsonl")
                reached = success_step(rows, cfg)
                last = rows[-1] if rows else {}
                bar.set_postfix_str(
                    f"{name} style={last.get('amp/style_reward', float('nan')):.3f} "
                    f"task={last.get('amp/task_reward', float('nan')):.3f}"
                )
                if reached is not None or done >= cfg.max_updates:
                    break
            bar.update(cfg.max_updates - done)
            pol = {"params": state.params, "obs_stats": state.obs_stats}
            disc = state.hook_states[0]
            meta = {
                "kind": POLICY_KIND if method == "stride" else f"jaxprior-{method}-policy/1",
                "method": method,
                "behaviour": i + 1,
                "behaviours": names[: i + 1],
                "env": cfg.env,
                "curriculum": cfglib.to_dict(cfg),
            }
            if method == "stride":
                meta["stride"] = cfglib.to_dict(setup.stride_config)
            for sub, tree in (("policy", pol), ("disc", disc)):
                with Checkpointer(bdir / sub, max_to_keep=1) as ck:
                    if ck.latest_step() is None:
                        ck.save(done, tree, metadata=meta)
            finals.append({**pol, "disc": disc})

            # Re-evaluate every behaviour so far with the policy as it is now (forgetting table).
            rows_f, trace_info = [], None
            for j in range(i + 1):
                nj = names[j]
                if method == "stride":
                    net = StridePolicy(setup.stride_config, j + 1)
                    params_j, stats_j = state.params, finals[j]["obs_stats"]
                elif method == "finetune":
                    net, params_j, stats_j = ppo.network, state.params, state.obs_stats
                else:
                    net, params_j, stats_j = ppo.network, finals[j]["params"], finals[j]["obs_stats"]
                ev, obs = setup.evaluate(ppo, net, setup.env(nj), params_j, stats_j, finals[j]["disc"],
                                         jax.random.PRNGKey(cfg.seed + 77 + j))
                rows_f.append({"method": method, "after": name, "after_index": i + 1, "behaviour": nj,
                               "behaviour_index": j + 1, "style": ev["style"], "task": ev["task"]})
                if j == i:
                    final_eval = ev
                    if method == "stride":
                        trace_info = net.policy_trace(params_j, obs)
            res = {
                "method": method,
                "behaviour": name,
                "index": i + 1,
                "epochs_to_threshold": int(reached) if reached is not None else cfg.max_updates,
                "reached": reached is not None,
                "updates": done,
                "env_steps": done * cfg.batch_size,
                "wall_s": time.perf_counter() - t0,
                "final_style": final_eval["style"],
                "final_task": final_eval["task"],
                "forgetting": rows_f,
            }
            if method == "stride":
                cb = codebook_from_params(state.params["codebook"], setup.stride_config)
                res["active_slices"] = int(cb.num_slices)
                res["active_codes"] = int(np.sum(np.asarray(cb.slice_id) >= 0))
                res["frozen_check"] = frozen_check(state.params, snapshots, setup.stride_config)
                res["mean_weights"] = np.asarray(trace_info["weights"]).reshape(-1, setup.stride_config.max_behaviours).mean(0).tolist()
                snapshots.append(state.params)
                weights.append(np.asarray(trace_info["weights"]))
                _write_json(bdir / "usage.json", {"steps": u_steps, "usage": u_rows})
                usage_steps += u_steps
                usage_rows += u_rows
            _write_json(bdir / "result.json", res)
            results.append(res)
            forgetting += rows_f
            prev = pol
            global_updates += done
            if method == "stride" and i == len(names) - 1:
                traces.append({"behaviour": name, "trace": jax.device_get(trace_info)})
    finally:
        bar.close()
    out = {"method": method, "behaviours": results, "forgetting": forgetting}
    if method == "stride":
        out["weights"] = weights
        out["traces"] = traces
        out["usage"] = {"steps": usage_steps, "usage": usage_rows}
        out["final_params"] = snapshots[-1] if snapshots else None
    _write_json(root / "results.json", {"method": method, "behaviours": results})
    return out


# ----------------------------------------------------------------------------------------------------
# The whole experiment: methods, speed-up (Fig. 4.5), forgetting table, analyses (Fig. 4.6, §4.6.3)
# ----------------------------------------------------------------------------------------------------


def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def _write_csv(path: pathlib.Path, rows: Sequence[dict]) -> None:
    import csv

    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow(r)


def speedup_table(results: dict, names: Sequence[str]) -> list[dict]:
    """Per behaviour: epochs of every method and baseline ÷ STRIDE epochs (Fig. 4.5); ``censored`` marks a
    ratio whose numerator or denominator hit the cap."""
    rows = []
    by = {m: {r["behaviour"]: r for r in results[m]["behaviours"]} for m in results}
    for i, n in enumerate(names):
        row = {"index": i + 1, "behaviour": n}
        for m in results:
            r = by[m].get(n)
            row[f"{m}_epochs"] = r["epochs_to_threshold"] if r else None
            row[f"{m}_reached"] = r["reached"] if r else None
        s = by.get("stride", {}).get(n)
        for m in results:
            if m == "stride":
                continue
            b = by[m].get(n)
            row[f"speedup_vs_{m}"] = (b["epochs_to_threshold"] / s["epochs_to_threshold"]) if (s and b) else None
            row[f"censored_vs_{m}"] = (not (s["reached"] and b["reached"])) if (s and b) else None
        rows.append(row)
    return rows


CURVE_KEYS: tuple[str, ...] = ("amp/style_reward", "amp/task_reward", "episode_length")


def training_curves(cfg: CurriculumConfig, out_dir) -> list[dict]:
    """The success-test inputs per PPO iteration of every method and behaviour found under ``out_dir``
    (``<method>/<NN>_<behaviour>/metrics.jsonl``), written as ``curves.csv`` (long format: method,
    behaviour, step and :data:`CURVE_KEYS`) and ``curves.png`` (one column per key, one panel row per
    behaviour, with the thresholds of ``cfg`` drawn). Returns the rows."""
    out = pathlib.Path(out_dir)
    names = [M.canonical_behaviour(b) for b in cfg.behaviours]
    rows, series = [], {}
    for m in cfg.methods:
        for i, n in enumerate(names):
            path = out / m / f"{i + 1:02d}_{_slug(n)}" / "metrics.jsonl"
            if not path.exists():
                continue
            for r in read_metrics(path):
                rows.append({"method": m, "behaviour": n, "step": int(r["step"]),
                             **{k: r.get(k, float("nan")) for k in CURVE_KEYS}})
                series.setdefault((m, n), []).append(rows[-1])
    if not rows:
        raise FileNotFoundError(f"training_curves: no <method>/<NN>_<behaviour>/metrics.jsonl under {out}")
    _write_csv(out / "curves.csv", rows)
    lines = {"amp/style_reward": cfg.style_threshold, "amp/task_reward": cfg.task_threshold,
             "episode_length": cfg.survival_threshold * cfg.ppo.episode_length}
    fig = _figure(3.6 * len(CURVE_KEYS), 2.6 * len(names))
    for bi, n in enumerate(names):
        for ki, k in enumerate(CURVE_KEYS):
            ax = fig.add_subplot(len(names), len(CURVE_KEYS), bi * len(CURVE_KEYS) + ki + 1)
            for m in cfg.methods:
                pts = series.get((m, n))
                if pts:
                    ax.plot([r["step"] for r in pts], [r[k] for r in pts], lw=1, label=m)
            if lines[k] > 0:
                ax.axhline(lines[k], ls="--", c="k", lw=0.8)
            ax.axvline(cfg.min_updates, ls=":", c="gray", lw=0.8)
            if k == "amp/style_reward":
                ax.set_yscale("symlog", linthresh=0.01)
                ax.set_ylim(bottom=0.0)
            ax.set_title(f"{n}: {k}", fontsize=8)
            ax.set_xlabel("PPO iteration", fontsize=7)
            ax.tick_params(labelsize=6)
            if bi == 0 and ki == 0:
                ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    return rows


def run_experiment(cfg: CurriculumConfig, out_dir, *, resume: bool = False, show_progress: bool = True) -> dict:
    """Every method of ``cfg.methods`` on the curriculum, then the comparison and the analyses in ``out_dir``:

    ``speedup.csv/png`` (Fig. 4.5), ``forgetting.csv/png``, and for STRIDE ``reuse_matrix.csv/png`` (all
    slices) and ``reuse_matrix_earlier.csv/png`` (only earlier slices, Fig. 4.6's columns) with row Gini
    coefficients and clustering order in ``reuse.json``, ``skill_trace.csv/png`` (last behaviour),
    ``usage_slices.csv/png``; ``curves.csv/png`` (:func:`training_curves`); ``summary.json``.
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    setup = _Setup(cfg)
    names = [M.canonical_behaviour(b) for b in cfg.behaviours]
    t0 = time.perf_counter()
    results = {}
    for m in cfg.methods:
        results[m] = run_curriculum(cfg, out, m, resume=resume, show_progress=show_progress, _setup=setup)
    summary: dict = {"behaviours": names, "methods": list(cfg.methods)}
    sp = speedup_table(results, names)
    _write_csv(out / "speedup.csv", sp)
    summary["speedup"] = sp
    fig = _figure(max(4, 1.2 * len(names)), 3.5)
    ax = fig.add_subplot(1, 1, 1)
    others = [m for m in results if m != "stride"]
    width = 0.8 / max(1, len(others))
    for k, m in enumerate(others):
        vals = [r.get(f"speedup_vs_{m}") or np.nan for r in sp]
        ax.bar(np.arange(len(names)) + k * width, vals, width, label=f"{m} ÷ stride")
    ax.axhline(1.0, ls="--", c="k", lw=1)
    ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2)
    ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("speed-up (epochs ratio)")
    ax.set_title("Fig. 4.5: baseline epochs ÷ STRIDE epochs", fontsize=9)
    if others:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "speedup.png", dpi=120)

    forg = [r for m in results for r in results[m]["forgetting"]]
    _write_csv(out / "forgetting.csv", forg)
    fig = _figure(4.0 * len(results), 3.2)
    for k, m in enumerate(results):
        ax = fig.add_subplot(1, len(results), k + 1)
        for j, n in enumerate(names):
            pts = [(r["after_index"], r["style"]) for r in results[m]["forgetting"] if r["behaviour_index"] == j + 1]
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, marker="o", label=n)
        ax.set_title(f"{m}: style of earlier behaviours", fontsize=9)
        ax.set_xlabel("after training behaviour #")
        ax.set_ylabel("mean style reward")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "forgetting.png", dpi=120)

    if "stride" in results:
        st = results["stride"]
        summary["frozen_check"] = [r.get("frozen_check") for r in st["behaviours"]]
        summary["active_slices"] = [r.get("active_slices") for r in st["behaviours"]]
        w_list = [np.asarray(r["mean_weights"])[None] for r in st["behaviours"]]
        n_s = len(names)
        mat = analysis.reuse_matrix(w_list, num_slices=setup.stride_config.max_behaviours)[:, :n_s]
        mat_e = analysis.reuse_matrix(w_list, num_slices=setup.stride_config.max_behaviours, include_current=False)[:, :n_s]
        analysis.write_matrix_csv(out / "reuse_matrix.csv", mat, names, names)
        analysis.write_matrix_csv(out / "reuse_matrix_earlier.csv", mat_e, names, names)
        analysis.plot_reuse_matrix(mat, out / "reuse_matrix.png", names, names, cluster=len(names) > 1)
        analysis.plot_reuse_matrix(mat_e, out / "reuse_matrix_earlier.png", names, names, cluster=len(names) > 1,
                                   title="Skill reuse from earlier slices (Fig. 4.6)")
        order, _ = analysis.cluster_rows(mat)
        reuse = {"matrix": mat.tolist(), "matrix_earlier": mat_e.tolist(), "gini": analysis.gini(mat).tolist(),
                 "gini_earlier": analysis.gini(mat_e[1:]).tolist() if n_s > 1 else [],
                 "cluster_order": [names[i] for i in order]}
        reuse["mean_gini"] = float(np.mean(reuse["gini"]))
        _write_json(out / "reuse.json", reuse)
        summary["reuse"] = reuse
        if st["traces"]:
            tr = st["traces"][-1]["trace"]
            recs = analysis.skill_trace({k: np.asarray(v) for k, v in tr.items()}, names, world=0)
            recs = recs[: cfg.trace_steps]
            analysis.write_records_csv(out / "skill_trace.csv", recs)
            w0 = np.asarray(tr["weights"])[: cfg.trace_steps, 0, :n_s]
            analysis.plot_skill_trace(recs, out / "skill_trace.png", weights=w0, slice_names=names)
            summary["trace_segments"] = len(analysis.trace_segments(recs))
        u = st["usage"]
        if u["steps"]:
            cb = codebook_from_params(st["final_params"]["codebook"], setup.stride_config)
            usage = analysis.usage_over_training(u["steps"], np.asarray(u["usage"]), slice_ids=np.asarray(cb.slice_id))
            analysis.write_usage_csv(out / "usage_slices.csv", usage, by="slice", names=names[: usage["slice_fraction"].shape[1]])
            analysis.plot_usage(usage, out / "usage_slices.png", by="slice", names=names[: usage["slice_fraction"].shape[1]])
    training_curves(cfg, out)
    summary["results"] = {m: results[m]["behaviours"] for m in results}
    summary["wall_s"] = time.perf_counter() - t0
    _write_json(out / "summary.json", summary)
    return summary
