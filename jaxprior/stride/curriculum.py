"""STRIDE's continual curriculum and its two baselines (thesis ch. 4: Alg. 4.1, §4.4.2, §4.5-4.6, Fig. 4.5-4.6).

:func:`run_curriculum` trains one method on a sequence of behaviours (§4.5.1), one PPO + AMP run per
behaviour (Table 4.1 hyper-parameters in the ``paper`` preset of ``experiments/stride.py``), and records
what Fig. 4.5, Fig. 4.6 and §4.6.3 report:

* ``stride``: :class:`~jaxprior.stride.policy.StridePolicy` ``(k)`` for behaviour ``k``; from the second
  behaviour on it starts from the previous behaviour's trained params after
  :meth:`~jaxprior.stride.policy.StridePolicy.grow` (earlier slices and decoders frozen, §4.4.2) and its
  observation normaliser;
* ``amp_scratch``: AMP (Peng et al. 2021), a fresh MLP Gaussian policy per behaviour (Fig. 4.5a-b baseline);
* ``finetune``: one continuous-latent (plain MLP) policy carried over from behaviour to behaviour and
  fine-tuned on each (the "no discrete skills" ablation; it shows forgetting);
* ``composite_motion``: Composite Motion (Xu et al. 2023a, :mod:`jaxprior.stride.composite`; the baseline of
  Table 4.2 and Fig. 4.5c): one discriminator per body part, a multi-objective PPO update, and from the
  second behaviour on the previous policy frozen as the meta policy of a new cooperative policy. Not in
  the default ``methods``; the ``cpu`` preset runs it.

Per behaviour: a reference sampler from that behaviour's clip (:mod:`jaxprior.stride.motion.amp_obs`),
PPO with :class:`~jaxprior.stride.amp.AMPHook`, trained until the success threshold or the cap by one
:func:`jaxprior.core.driver.run_ppo` run (its checkpoints, NaN guard, metrics and resume) whose ``stop``
callback applies the success test after every segment of ``ppo.updates_per_chunk`` iterations; then a
policy checkpoint (``policy/``: params + observation normaliser, the one :mod:`jaxprior.stride.surgery`
edits) and the discriminator (``disc/``), and a re-evaluation of every earlier behaviour (forgetting
table, :func:`jaxprior.core.rollout.policy_rollout`). For ``stride`` the earlier slots (encoders, composer,
decoders D_j, critic) and codebook slices are compared leaf by leaf with their state when their own
behaviour finished; the result is stored as ``frozen_check`` and must read ``ok``. So STRIDE's rows of the
forgetting table cannot change (zero forgetting by construction: behaviour ``j`` is re-evaluated on the frozen
slots ``<= j``); what the design does not guarantee, each behaviour through the final policy with the final
composer over all slots, is ``final_composer.csv`` (:func:`_final_composer_rows`).

Success threshold and epochs
----------------------------
The thesis reports "epochs to the success threshold" (Fig. 4.4-4.5) without giving the threshold. Here a
behaviour succeeds at the first PPO iteration at which the mean over the last ``success_window``
iterations of the rollout's per-step style reward (``amp/style_reward``, the AMP reward of the hook) is at
least ``style_threshold`` *and* that of the per-step task reward (``amp/task_reward``, the env reward) is at
least ``task_threshold`` *and*, when ``survival_threshold > 0``, that of ``episode_length`` (each world's
last finished episode, PPO's metric) is at least ``survival_threshold × ppo.episode_length`` (ours: the
only one of the three that small CPU budgets move measurably, see ``experiments/stride.py``).
With ``style_from_below`` the style threshold counts as reached only by a curve that was under it first
(after ``min_updates``): the style reward of an untrained discriminator starts near log 2 ≈ 0.69 and falls as
D trains (with Table 4.1's α_D = 1e-5 slowly: hundreds of iterations), so without it any threshold under that
start passes before the policy has learnt anything.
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
* ``env='toy'`` is :class:`~jaxprior.stride.toy_env.StyleToyEnv`, a pure-JAX stand-in with the humanoid's observation layout and an
  ``amp_obs`` info, for tests and quick checks (not a thesis experiment).
"""

from __future__ import annotations

import dataclasses
import gc
import json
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
from jaxprior.core import parallel
from jaxprior.core.ppo import PPOConfig, make_train
from jaxprior.core.driver import run_ppo
from jaxprior.core.rollout import policy_rollout
from jaxprior.stride.motion.gaits import BEHAVIOURS, canonical_behaviour
from jaxprior.stride.motion import motions
from jaxprior.stride import analysis
from jaxprior.stride.amp import AMPConfig, AMPHook
from jaxprior.stride.composite import CompositeConfig, CompositeHook, CompositePolicy
from jaxprior.stride.motion.amp_obs import ReferenceSampler
from jaxprior.stride.policy import StrideConfig, StridePolicy, codebook_from_params
from jaxprior.stride.task_env import TaskEnvConfig
from jaxprior.stride.toy_env import StyleToyEnv, toy_reference

__all__ = [
    "ORDER_1",
    "ORDER_2",
    "METHODS",
    "DEFAULT_METHODS",
    "CurriculumConfig",
    "run_curriculum",
    "unfinished_runs",
    "frozen_check",
    "success_step",
    "POLICY_KIND",
    "CurriculumSetup",
    "behaviour_slug",
    "behaviour_dir",
    "json_default",
    "write_json",
]

#: §4.5.1, root Run (= :data:`jaxprior.stride.motion.gaits.BEHAVIOURS`).
ORDER_1: tuple[str, ...] = tuple(BEHAVIOURS)
#: Our reading of §4.6.1.1's Order 2 (root Walk); see the module docstring.
ORDER_2: tuple[str, ...] = (
    "Walk", "Run", "Crouch-Walk", "Stoop-Walk", "Jaunty-Walk", "Stomp-Walk", "Limp-Walk", "Joyful-Walk",
)
METHODS: tuple[str, ...] = ("stride", "amp_scratch", "finetune", "composite_motion")
#: The methods of a config that names none (``composite_motion`` is switched on by ``methods=...``).
DEFAULT_METHODS: tuple[str, ...] = ("stride", "amp_scratch", "finetune")
#: ``metadata["kind"]`` of a policy checkpoint written by :func:`run_curriculum`.
POLICY_KIND = "jaxprior-stride-policy/1"


def _default_stride() -> StrideConfig:
    # Sizes are the humanoid's (244-d frames, heading goal, 17 actions); run_curriculum takes them from the env.
    return StrideConfig(frame_size=244, goal_size=3, action_size=17)


@dataclasses.dataclass(frozen=True)
class CurriculumConfig:
    """One continual curriculum of STRIDE and its baselines (defaults: CPU-sized; presets in experiments/stride.py)."""

    behaviours: tuple[str, ...] = field(ORDER_1, doc="Behaviour order (§4.5.1 Order 1, root Run; ORDER_2: root Walk).")
    methods: tuple[str, ...] = field(DEFAULT_METHODS, doc="Methods trained: stride, amp_scratch, finetune, "
                                     "composite_motion (Composite Motion, Xu et al. 2023a).")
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
    style_from_below: bool = field(
        False,
        doc="Success needs the trailing style mean to have been below style_threshold first (from min_updates on): an "
        "untrained discriminator pays about log 2 to any motion, so a curve that starts above the threshold has not "
        "reached it (ours; the paper preset sets it).",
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
    keep_checkpoints: int = field(2, doc="Training checkpoints kept per behaviour run.", low=1, inert=True)
    num_devices: int = field(1, doc="Devices every behaviour's PPO + AMP worlds are split over (0 = all visible "
                             "devices, 1 = one device; docs/multi_device.md); ppo.num_envs must be a multiple of it.",
                             low=0, inert=True)
    ppo: PPOConfig = field(factory=PPOConfig, doc="PPO hyper-parameters (total_env_steps is set from max_updates).")
    amp: AMPConfig = field(factory=AMPConfig, doc="AMP discriminator / style reward.")
    stride: StrideConfig = field(factory=_default_stride, doc="STRIDE network (frame/goal/action sizes come from the env).")
    composite: CompositeConfig = field(factory=CompositeConfig, doc="Composite Motion baseline (method composite_motion).")
    task_env: TaskEnvConfig = field(factory=TaskEnvConfig, doc="Humanoid task env (env='humanoid').")
    toy_window: int = field(4, doc="StyleToyEnv: frames in the observation window (env='toy').", low=1)

    def __post_init__(self):
        cfglib.validate(self)
        if not self.behaviours:
            raise cfglib.ConfigError("CurriculumConfig.behaviours: expected at least one behaviour, got ()")
        names = [canonical_behaviour(b) for b in self.behaviours]
        if len(set(names)) != len(names):
            raise cfglib.ConfigError(f"CurriculumConfig.behaviours: behaviours must be distinct, got {self.behaviours}")
        for m in self.methods:
            if m not in METHODS:
                raise cfglib.ConfigError(f"CurriculumConfig.methods: expected items of {METHODS}, got {m!r}")
        if len(set(self.methods)) != len(self.methods):
            raise cfglib.ConfigError(f"CurriculumConfig.methods: methods must be distinct, got {self.methods}")
        for r in self.composite.references:
            if r:
                try:
                    canonical_behaviour(r)
                except ValueError as e:
                    raise cfglib.ConfigError(f"CurriculumConfig.composite.references: {e}") from None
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
# Helpers
# ----------------------------------------------------------------------------------------------------


def success_step(rows: Sequence[dict], cfg: CurriculumConfig) -> Optional[int]:
    """First PPO iteration (``row['step']``) at which the trailing ``success_window`` means of
    ``amp/style_reward`` and ``amp/task_reward`` both reach their thresholds (and, with
    ``survival_threshold > 0``, that of ``episode_length`` reaches ``survival_threshold ×
    ppo.episode_length``); ``None`` if none does. A missing metric counts as NaN (never succeeds). With
    ``style_from_below`` (and ``style_threshold > 0``) the search starts after the first iteration whose trailing
    style mean is below ``style_threshold``."""
    w = cfg.success_window
    armed = not (cfg.style_from_below and cfg.style_threshold > 0)
    style = np.asarray([r.get("amp/style_reward", np.nan) for r in rows], np.float64)
    task = np.asarray([r.get("amp/task_reward", np.nan) for r in rows], np.float64)
    length = np.asarray([r.get("episode_length", np.nan) for r in rows], np.float64)
    min_length = cfg.survival_threshold * cfg.ppo.episode_length
    for t in range(w - 1, len(rows)):
        if int(rows[t]["step"]) < cfg.min_updates:
            continue
        win = slice(t - w + 1, t + 1)
        s, k = np.mean(style[win]), np.mean(task[win])
        if not armed:
            armed = bool(s < cfg.style_threshold)
            continue
        alive = cfg.survival_threshold <= 0 or np.mean(length[win]) >= min_length
        if s >= cfg.style_threshold and k >= cfg.task_threshold and alive:
            return int(rows[t]["step"])
    return None


def behaviour_slug(name: str) -> str:
    """A behaviour name as a directory-name part: lower case, runs of other characters as ``_`` (``Crouch-Walk``
    → ``crouch_walk``)."""
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def behaviour_dir(index: int, name: str) -> str:
    """The directory of behaviour ``index`` (0-based) of a method's run: ``<NN>_<slug>`` (``01_run``)."""
    return f"{index + 1:02d}_{behaviour_slug(name)}"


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


def json_default(x):
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as Python numbers and lists."""
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def write_json(path: pathlib.Path, obj) -> None:
    """Write ``obj`` as indented JSON (:func:`json_default` for numpy values) through a temporary file, so an
    interrupted write leaves the old file or none."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=json_default) + "\n")
    tmp.replace(path)


# ----------------------------------------------------------------------------------------------------
# The runner
# ----------------------------------------------------------------------------------------------------


class CurriculumSetup:
    """Envs, reference samplers, AMP hooks, compiled PPOs and evaluators shared by the methods of one experiment.

    Building a PPO compiles it; one setup handed to several :func:`run_curriculum` calls (``setup=``) makes them
    share every compiled program: :func:`jaxprior.stride.experiment.train` uses one for all methods, and
    :func:`jaxprior.stride.adaptation.run_adaptation` one for the base and every branch.

    Attributes:
      cfg: the :class:`CurriculumConfig` it was built for.
      stride_config: ``cfg.stride`` with the frame/goal/action sizes and window of the env.
      ppo_config: ``cfg.ppo`` with ``total_env_steps = max_updates × batch``.
    """

    def __init__(self, cfg: CurriculumConfig):
        self.cfg = cfg
        self._envs: dict = {}
        self._refs: dict = {}
        self._ppo: dict = {}
        self._init: dict = {}
        self._eval: dict = {}
        # One mesh for every behaviour's PPO (None for one device: the single-device programs, unchanged).
        self.mesh = parallel.mesh_for(cfg.num_devices)
        if self.mesh is not None:  # refused before any run directory is written or anything compiles
            parallel.check_batch(self.mesh, "ppo.num_envs", cfg.ppo.num_envs)
        env0 = self.env(cfg.behaviours[0])
        self.stride_config = dataclasses.replace(cfg.stride, **env0.stride_sizes())
        self.ppo_config = dataclasses.replace(cfg.ppo, total_env_steps=cfg.max_updates * cfg.batch_size)

    def own_env(self) -> bool:
        """Whether each behaviour gets its own env: reference-state init needs the behaviour's clip."""
        return self.cfg.env != "toy" and self.cfg.task_env.reference_init_prob > 0

    def env(self, behaviour: str):
        """The env of ``behaviour`` (one shared env unless :meth:`own_env`)."""
        c = self.cfg
        if c.env == "toy":
            key = "toy"
            if key not in self._envs:
                self._envs[key] = StyleToyEnv(c.toy_window, c.task_env.amp_frames)
            return self._envs[key]
        from jaxprior.stride.task_env import make_task_env

        # Without reference-state init all behaviours share one env (one compile for the baselines).
        key = behaviour if self.own_env() else "shared"
        if key not in self._envs:
            self._envs[key] = make_task_env(c.task_env, clip_seconds=c.clip_seconds, behaviours=[behaviour])
        return self._envs[key]

    def reference(self, behaviour: str) -> ReferenceSampler:
        """The reference windows of ``behaviour``'s clip (cached)."""
        if behaviour not in self._refs:
            c = self.cfg
            if c.env == "toy":
                self._refs[behaviour] = toy_reference(behaviour, c.task_env.amp_frames, seed=c.seed)
            else:
                from jaxprior.envs import humanoid
                from jaxprior.stride.motion import amp_obs

                clip = motions.generate(behaviour, c.clip_seconds, humanoid.CONTROL_FPS)
                self._refs[behaviour] = amp_obs.reference_sampler([clip], n=c.task_env.amp_frames)
            # One static name for every behaviour: the sampler's names are pytree aux data, so distinct
            # names would make jit retrace the shared baseline PPO and evaluators per behaviour (same shapes).
            self._refs[behaviour] = self._refs[behaviour].replace(names=("reference",))
        return self._refs[behaviour]

    def hook(self, behaviour: str, method: str = "stride"):
        """A fresh AMP hook on ``behaviour``'s reference; for ``composite_motion`` a
        :class:`~jaxprior.stride.composite.CompositeHook` whose parts imitate ``behaviour`` (or the behaviour
        ``composite.references`` names for a part)."""
        if method != "composite_motion":
            return AMPHook(self.reference(behaviour), self.cfg.amp)
        cc = self.cfg.composite
        names = cc.references or ("",) * len(cc.parts)
        refs = {p: self.reference(canonical_behaviour(r) if r else behaviour) for p, r in zip(cc.parts, names)}
        return CompositeHook(refs, self.cfg.env, self.cfg.amp, cc)

    def composite_policy(self, index: int) -> CompositePolicy:
        """Composite Motion's network for behaviour ``index`` (0-based): depth ``index`` (meta policies below)."""
        c, env = self.cfg, self.env(self.cfg.behaviours[0])
        return CompositePolicy(env.action_size, len(c.composite.parts) + 1, index, tuple(c.ppo.policy_hidden),
                               tuple(c.ppo.value_hidden), c.ppo.activation, c.ppo.distribution, c.composite.gate_init)

    def ppo(self, method: str, index: int, behaviour: str):
        """The PPO of ``method`` for behaviour ``index`` (0-based): STRIDE ``(index + 1)``, the shared MLP, or
        Composite Motion's depth-``index`` policy with its multi-objective update."""
        env = self.env(behaviour)
        config = self.ppo_config
        if method == "stride":
            key = ("stride", index, id(env))
            network = StridePolicy(self.stride_config, index + 1)
        elif method == "composite_motion":
            key = ("composite", index, id(env))
            network = self.composite_policy(index)
            # the combined advantage is already a weighted sum of standardised ones (composite.py)
            config = dataclasses.replace(config, normalize_advantages=False)
        else:  # both baselines: the default MLP ActorCritic, one compiled PPO per env
            key = ("mlp", id(env))
            network = None
        if key not in self._ppo:
            self._ppo[key] = make_train(config, env, hooks=[self.hook(behaviour, method)], network=network,
                                        mesh=self.mesh)
        return self._ppo[key]

    def release(self, method: str, index: int, behaviour: str) -> None:
        """Drop the compiled PPO (chunk and init programs) of STRIDE's or Composite Motion's behaviour ``index``:
        its network exists for that behaviour only, so no later behaviour runs it. On the CPU each compiled
        XLA program holds thousands of memory maps until it is freed, and a curriculum that kept all of them
        reached the kernel's ``vm.max_map_count`` (65,530) within 7 of 8 humanoid behaviours of the cpu preset
        (LLVM "Cannot allocate memory", then a crash). The baselines' shared MLP PPO and the evaluation programs
        (reused by the forgetting table) are kept, unless each behaviour has its own env (reference-state init),
        whose MLP PPO then serves that behaviour only; a later :meth:`ppo` call builds a released one again."""
        env = self.env(behaviour)
        if method in ("stride", "composite_motion"):
            key = ("stride" if method == "stride" else "composite", index, id(env))
        elif self.own_env():
            key = ("mlp", id(env))
        else:
            return
        ppo = self._ppo.pop(key, None)
        if ppo is not None:
            self._init.pop(id(ppo), None)
            del ppo
            gc.collect()  # the PPO and its jitted chunks form reference cycles: free their programs now

    def init_state(self, ppo, key):
        """``ppo.init(key)``, compiled once per PPO (with a mesh: built in its sharded layout)."""
        if id(ppo) not in self._init:
            if self.mesh is None:
                self._init[id(ppo)] = jax.jit(ppo.init)
            else:
                abstract = jax.eval_shape(ppo.init, key)
                self._init[id(ppo)] = jax.jit(ppo.init, out_shardings=parallel.train_state_shardings(abstract, self.mesh))
        return self._init[id(ppo)](key)

    def evaluate(self, ppo, network, env, params, stats, hook_state, key) -> tuple[dict, jax.Array]:
        """Mean per-step task and style rewards of the deterministic policy over ``eval_steps`` steps of
        ``eval_envs`` worlds (:func:`~jaxprior.core.rollout.policy_rollout`, auto-reset), and the
        normalised observations it saw ``(eval_steps, eval_envs, obs)``."""
        c = self.cfg
        composite = isinstance(network, CompositePolicy)
        ck = (network if isinstance(network, (StridePolicy, CompositePolicy)) else id(network), id(env))
        fn = self._eval.get(ck)
        if fn is None:
            if composite:  # the parts' mean style reward; its part samplers are the state's, swapped per call
                hook = self.hook(self.cfg.behaviours[0], "composite_motion")
            else:
                hook = AMPHook(hook_state.reference, c.amp)
            norm = self.ppo_config.normalize_obs

            def run(params, stats, hook_state, key):
                k_env, _ = jax.random.split(key)
                seen = lambda obs: rl.normalize(stats, obs) if norm else obs  # noqa: E731

                def act(obs, _key):
                    out = network.apply(params, seen(obs))
                    return out.dist.postprocess(out.dist.mode())

                def emit(obs, so):
                    return so.reward, hook.style_reward(hook_state, so.info[c.amp.obs_key]), seen(obs)

                r, s, obs = policy_rollout(act, env, k_env, num_envs=c.eval_envs, steps=c.eval_steps,
                                           episode_length=self.ppo_config.episode_length, emit=emit)["emitted"]
                return {"task": jnp.mean(r), "style": jnp.mean(s)}, obs

            fn = jax.jit(run)
            self._eval[ck] = fn
        out, obs = fn(params, stats, hook_state, key)
        return {k: float(v) for k, v in jax.device_get(out).items()}, obs


def _policy_target(setup: CurriculumSetup, method: str, index: int, ppo):
    obs_size = ppo.env.observation_size
    if method == "stride":
        net = StridePolicy(setup.stride_config, index + 1)
    elif method == "composite_motion":
        net = setup.composite_policy(index)
    else:
        net = ppo.network
    params = jax.eval_shape(lambda k: net.init(k, obs_size), jax.random.PRNGKey(0))
    return {"params": params, "obs_stats": jax.eval_shape(lambda: rl.running_stats_init((obs_size,)))}


def _load_finished(setup: CurriculumSetup, method: str, index: int, behaviour: str, bdir: pathlib.Path):
    ppo = setup.ppo(method, index, behaviour)
    with Checkpointer(bdir / "policy", create=False) as ck:
        pol, _ = ck.restore(_policy_target(setup, method, index, ppo))
    hook = setup.hook(behaviour, method)
    target = jax.eval_shape(lambda k: hook.init(k, ppo.env), jax.random.PRNGKey(0))
    with Checkpointer(bdir / "disc", create=False) as ck:
        disc, _ = ck.restore(target)
    return pol, disc


@dataclasses.dataclass
class _Record:
    """What one method's curriculum has produced so far (finished behaviours, in order)."""

    method: str
    results: list = dataclasses.field(default_factory=list)  # per-behaviour result dicts
    forgetting: list = dataclasses.field(default_factory=list)  # forgetting-table rows
    weights: list = dataclasses.field(default_factory=list)  # stride: composer weights of each final evaluation
    traces: list = dataclasses.field(default_factory=list)  # stride: policy trace of the last behaviour
    usage_steps: list = dataclasses.field(default_factory=list)  # stride: codebook usage snapshots (global step)
    usage_rows: list = dataclasses.field(default_factory=list)
    snapshots: list = dataclasses.field(default_factory=list)  # stride: params after each behaviour
    finals: list = dataclasses.field(default_factory=list)  # per behaviour: {"params", "obs_stats", "disc"}
    prev: Optional[dict] = None  # the last finished policy {"params", "obs_stats"}
    updates: int = 0  # PPO iterations of the finished behaviours

    def finish(self, res: dict, pol: dict, disc, usage: Optional[dict]) -> None:
        self.results.append(res)
        self.forgetting += res["forgetting"]
        if usage is not None:
            self.usage_steps += usage["steps"]
            self.usage_rows += usage["usage"]
        self.finals.append({**pol, "disc": disc})
        self.prev = pol
        self.updates += res["updates"]


def _resume_finished(setup: CurriculumSetup, rec: _Record, index: int, name: str, bdir: pathlib.Path) -> None:
    """Reload behaviour ``index``, finished in an earlier run, into ``rec``."""
    res = json.loads((bdir / "result.json").read_text())
    pol, disc = _load_finished(setup, rec.method, index, name, bdir)
    usage = json.loads((bdir / "usage.json").read_text()) if (bdir / "usage.json").exists() else None
    if rec.method == "stride":
        rec.snapshots.append(pol["params"])
        rec.weights.append(np.asarray(res["mean_weights"])[None])
    rec.finish(res, pol, disc, usage)


def _final_trace(setup: CurriculumSetup, rec: _Record, index: int, name: str) -> dict:
    """The STRIDE policy trace of finished behaviour ``index`` reloaded into ``rec``: the same evaluation rollout
    (same key, its own normaliser and discriminator) and trace as :func:`_forgetting_rows` made when it finished."""
    final = rec.finals[index]
    net = StridePolicy(setup.stride_config, index + 1)
    _, obs = setup.evaluate(setup.ppo("stride", index, name), net, setup.env(name), final["params"],
                            final["obs_stats"], final["disc"], jax.random.PRNGKey(setup.cfg.seed + 77 + index))
    return net.policy_trace(final["params"], obs)


def _start_state(setup: CurriculumSetup, rec: _Record, index: int, name: str):
    """The fresh train state of behaviour ``index``: PPO init and a new discriminator; for ``stride``,
    ``finetune`` and ``composite_motion`` the previous behaviour's params and normaliser (STRIDE grown by one
    slot, §4.4.2; Composite Motion's previous policy frozen as the meta policy of a new cooperative one)."""
    method, ppo, env = rec.method, setup.ppo(rec.method, index, name), setup.env(name)
    key = jax.random.PRNGKey(setup.cfg.seed + 1000 * index)
    state = setup.init_state(ppo, key)
    k_hook, k_grow = jax.random.split(jax.random.fold_in(key, 7))
    state = state.replace(hook_states=(setup.hook(name, method).init(k_hook, env),))
    prev = rec.prev
    if prev is not None and setup.mesh is not None:  # e.g. restored from a checkpoint onto one device
        prev = jax.device_put(prev, parallel.replicated(setup.mesh))
    if prev is not None and method in ("stride", "finetune", "composite_motion"):
        params = prev["params"]
        if method == "stride":
            obs = rl.normalize(prev["obs_stats"], state.worlds.obs)
            params = StridePolicy(setup.stride_config, index).grow(params, k_grow, obs)
        elif method == "composite_motion":
            params = setup.composite_policy(index - 1).grow(params, k_grow, env.observation_size)
        state = state.replace(params=params, obs_stats=prev["obs_stats"], opt_state=ppo.optimizer.init(params))
    return state


def _train_behaviour(setup: CurriculumSetup, rec: _Record, index: int, name: str, bdir: pathlib.Path, bar,
                     config_dict: dict, resume_step: Optional[int] = None):
    """Train behaviour ``index`` with one :func:`~jaxprior.core.driver.run_ppo` run until :func:`success_step`
    finds the threshold or the cap, resuming from ``bdir/checkpoints`` when it holds one.

    The driver's ``stop`` callback sees each chunk's rows: they are accumulated here for the success test,
    and for ``stride`` the codebook usage is snapshotted per chunk (``usage_partial.json``).
    ``resume_step`` resumes from that checkpoint instead of the newest when ``bdir/checkpoints`` holds it.
    Returns ``(state, iterations done, success iteration or None, usage snapshots)``.
    """
    cfg = setup.cfg
    ckdir = bdir / "checkpoints"
    resuming = ckdir.is_dir() and any(p.name.isdigit() for p in ckdir.iterdir())
    rows: list[dict] = []
    usage = {"steps": [], "usage": []}
    start = 0
    if resuming:
        with Checkpointer(ckdir) as ck:
            steps = ck.all_steps()
        if resume_step not in steps:
            resume_step = None
        start = int(resume_step if resume_step is not None else (steps[-1] if steps else 0))
        bar.update(start)
        if (bdir / "metrics.jsonl").exists():
            rows = [r for r in read_metrics(bdir / "metrics.jsonl") if int(r["step"]) <= start]
        if (bdir / "usage_partial.json").exists():
            u = json.loads((bdir / "usage_partial.json").read_text())
            kept = [k for k, s in enumerate(u["steps"]) if s <= rec.updates + start]
            usage = {"steps": [u["steps"][k] for k in kept], "usage": [u["usage"][k] for k in kept]}
    else:
        resume_step = None

    def stop(state, done: int, chunk_rows: list[dict]) -> bool:
        first = done - len(chunk_rows) + 1
        rows.extend({"step": first + k, **r} for k, r in enumerate(chunk_rows))
        if rec.method == "stride":
            usage["steps"].append(rec.updates + done)
            usage["usage"].append(np.asarray(state.params["codebook"]["usage"]).tolist())
            write_json(bdir / "usage_partial.json", usage)
        return success_step(rows, cfg) is not None

    finished = resuming and (start >= cfg.max_updates or success_step(rows, cfg) is not None)
    summary = run_ppo(
        setup.ppo(rec.method, index, name), run_dir=bdir, seed=cfg.seed + 1000 * index,
        config_dict={**config_dict, "behaviour": name, "index": index}, resume=resuming, resume_step=resume_step,
        keep_checkpoints=cfg.keep_checkpoints, show_progress=False, evaluate=False,
        stop_after_updates=start if finished else cfg.max_updates,
        initial_state=None if resuming else _start_state(setup, rec, index, name), bar=bar, stop=stop,
        postfix=("amp/style_reward", "amp/task_reward", "episode_length"),
    )
    return summary["state"], summary["updates"], success_step(rows, cfg), usage


def _save_policy(setup: CurriculumSetup, rec: _Record, index: int, names: Sequence[str], bdir: pathlib.Path,
                 state, done: int) -> tuple[dict, object]:
    """Write the finished behaviour's ``policy/`` (params + observation normaliser) and ``disc/`` checkpoints
    (once); returns ``(policy, discriminator state)``."""
    cfg, method = setup.cfg, rec.method
    pol = {"params": state.params, "obs_stats": state.obs_stats}
    disc = state.hook_states[0]
    meta = {
        "kind": POLICY_KIND if method == "stride" else f"jaxprior-{method}-policy/1",
        "method": method,
        "behaviour": index + 1,
        "behaviours": list(names[: index + 1]),
        "env": cfg.env,
        "curriculum": cfglib.to_dict(cfg),
    }
    if method == "stride":
        meta["stride"] = cfglib.to_dict(setup.stride_config)
    for sub, tree in (("policy", pol), ("disc", disc)):
        with Checkpointer(bdir / sub, max_to_keep=1) as ck:
            if ck.latest_step() is None:
                ck.save(done, tree, metadata=meta)
    return pol, disc


def _forgetting_rows(setup: CurriculumSetup, rec: _Record, index: int, names: Sequence[str], state,
                     finals: Sequence[dict]) -> tuple[list[dict], dict, Optional[dict]]:
    """Re-evaluate behaviours ``0 .. index`` with the policy as it is now (forgetting table); ``finals`` holds
    every finished behaviour's policy and discriminator, this one's last. Returns ``(rows, this behaviour's
    evaluation, its STRIDE policy trace or None)``."""
    cfg, method = setup.cfg, rec.method
    rows, final_eval, trace_info = [], None, None
    ppo = setup.ppo(method, index, names[index])
    for j in range(index + 1):
        nj = names[j]
        if method == "stride":
            net = StridePolicy(setup.stride_config, j + 1)
            params_j, stats_j = state.params, finals[j]["obs_stats"]
        elif method in ("finetune", "composite_motion"):  # one controller for all: the current one
            net, params_j, stats_j = ppo.network, state.params, state.obs_stats
        else:
            net, params_j, stats_j = ppo.network, finals[j]["params"], finals[j]["obs_stats"]
        ev, obs = setup.evaluate(ppo, net, setup.env(nj), params_j, stats_j, finals[j]["disc"],
                                 jax.random.PRNGKey(cfg.seed + 77 + j))
        rows.append({"method": method, "after": names[index], "after_index": index + 1, "behaviour": nj,
                     "behaviour_index": j + 1, "style": ev["style"], "task": ev["task"]})
        if j == index:
            final_eval = ev
            if method == "stride":
                trace_info = net.policy_trace(params_j, obs)
    return rows, final_eval, trace_info


def _final_composer_rows(setup: CurriculumSetup, rec: _Record, names: Sequence[str]) -> list[dict]:
    """STRIDE's forgetting that the design does not rule out: after the whole curriculum, every behaviour ``j``
    run through the *final* policy — ``StridePolicy(n)`` with the final params, i.e. the last slot's encoders
    and composer over all ``n`` decoders, and the final observation normaliser — scored by behaviour ``j``'s
    own discriminator, with the evaluation key of its figure at the end of its own training (so only the policy
    differs). Rows for :func:`jaxprior.stride.analysis.final_composer_table`."""
    final, n = rec.finals[-1], len(rec.finals)
    net = StridePolicy(setup.stride_config, n)
    evals = []
    for j in range(n):  # ``evaluate`` does not use its ``ppo`` argument
        ev, _ = setup.evaluate(None, net, setup.env(names[j]), final["params"], final["obs_stats"],
                               rec.finals[j]["disc"], jax.random.PRNGKey(setup.cfg.seed + 77 + j))
        evals.append(ev)
    return analysis.final_composer_table(rec.results, evals)


def _result(setup: CurriculumSetup, rec: _Record, index: int, name: str, state, done: int,
            reached: Optional[int], wall_s: float, forgetting: list, final_eval: dict, trace_info) -> dict:
    """The ``result.json`` of a finished behaviour (for ``stride`` also the codebook, frozen-slot check and
    mean composer weights; the STRIDE snapshot and weights are appended to ``rec``)."""
    cfg = setup.cfg
    res = {
        "method": rec.method,
        "behaviour": name,
        "index": index + 1,
        "epochs_to_threshold": int(reached) if reached is not None else cfg.max_updates,
        "reached": reached is not None,
        "updates": done,
        "env_steps": done * cfg.batch_size,
        "wall_s": wall_s,
        "final_style": final_eval["style"],
        "final_task": final_eval["task"],
        "forgetting": forgetting,
    }
    if rec.method == "stride":
        sc = setup.stride_config
        cb = codebook_from_params(state.params["codebook"], sc)
        weights = np.asarray(trace_info["weights"])
        res["active_slices"] = int(cb.num_slices)
        res["active_codes"] = int(np.sum(np.asarray(cb.slice_id) >= 0))
        res["frozen_check"] = frozen_check(state.params, rec.snapshots, sc)
        res["mean_weights"] = weights.reshape(-1, sc.max_behaviours).mean(0).tolist()
        rec.snapshots.append(state.params)
        rec.weights.append(weights)
    return res


def outcome(res: dict) -> str:
    """One finished behaviour for the progress bar's postfix: where it met the success threshold, or that it
    hit the cap without."""
    if res["reached"]:
        return f"{res['behaviour']}: threshold met at update {res['epochs_to_threshold']}"
    return f"{res['behaviour']}: threshold not met by the cap ({res['updates']} updates)"


def _method_root(out_dir, method: str, resume: bool) -> pathlib.Path:
    if method not in METHODS:
        raise ValueError(f"run_curriculum: method must be one of {METHODS}, got {method!r}")
    root = pathlib.Path(out_dir) / method
    if root.exists() and any(root.iterdir()) and not resume:
        raise FileExistsError(f"{root} already holds a curriculum run; pass resume=True (--resume) or another out dir")
    root.mkdir(parents=True, exist_ok=True)
    return root


def run_curriculum(
    cfg: CurriculumConfig,
    out_dir,
    method: str = "stride",
    *,
    resume: bool = False,
    show_progress: bool = True,
    setup: Optional[CurriculumSetup] = None,
    resume_step: Optional[int] = None,
) -> dict:
    """Train ``method`` on ``cfg.behaviours`` in order; outputs under ``out_dir/<method>/``.

    Layout: ``<NN>_<behaviour>/`` (:func:`behaviour_dir`) holds run_ppo's ``metrics.jsonl``, ``checkpoints/``,
    the final ``policy/`` (params + obs normaliser; metadata ``kind = POLICY_KIND``, the StrideConfig,
    behaviour names) and ``disc/`` checkpoints, ``usage.json`` (codebook usage snapshots, stride) and
    ``result.json`` (written last: the behaviour is finished). ``results.json`` sums up the method.

    ``resume=True`` continues after the last finished behaviour and inside an unfinished one from its
    newest checkpoint; without it an ``out_dir/<method>`` holding results is refused. ``setup`` shares the
    envs and compiled programs of an earlier call (:class:`CurriculumSetup` of the same ``cfg`` sizes).
    ``resume_step`` resumes the unfinished behaviour from that checkpoint when it holds it (else the newest);
    :func:`unfinished_runs` and :func:`jaxprior.core.driver.runs_holding_step` check beforehand that one does.

    Returns ``{"method", "behaviours": [per-behaviour result], "forgetting": [rows], "weights": [...],
    "traces": [...], "usage": {...}, "final_params", "final_composer": [rows]}`` (weights/traces/usage/final_params
    and the final-composer rows of :func:`_final_composer_rows` for stride only).
    """
    setup = setup or CurriculumSetup(cfg)
    root = _method_root(out_dir, method, resume)
    names = [canonical_behaviour(b) for b in cfg.behaviours]
    config_dict = {"curriculum": cfg, "method": method}
    rec = _Record(method)
    # The bar counts the PPO iterations actually run; its total is the cap of every behaviour, so a curriculum
    # whose behaviours meet the threshold early ends below 100 % (the postfix says where each one did).
    bar = progress(len(names) * cfg.max_updates, unit="update", disable=None if show_progress else True,
                   desc=f"{method}: {len(names)} behaviours, each until success or {cfg.max_updates} updates")
    try:
        for i, name in enumerate(names):
            bdir = root / behaviour_dir(i, name)
            if (bdir / "result.json").exists():  # finished earlier: reload and move on
                _resume_finished(setup, rec, i, name, bdir)
                bar.update(rec.results[-1]["updates"])
                bar.set_postfix_str(outcome(rec.results[-1]))
                if method == "stride" and i == len(names) - 1:  # the skill trace, as the uninterrupted run has it
                    rec.traces.append({"behaviour": name, "trace": jax.device_get(_final_trace(setup, rec, i, name))})
                continue
            t0 = time.perf_counter()
            state, done, reached, usage = _train_behaviour(setup, rec, i, name, bdir, bar, config_dict,
                                                           resume_step if resume else None)
            pol, disc = _save_policy(setup, rec, i, names, bdir, state, done)
            finals = rec.finals + [{**pol, "disc": disc}]
            rows_f, final_eval, trace_info = _forgetting_rows(setup, rec, i, names, state, finals)
            res = _result(setup, rec, i, name, state, done, reached, time.perf_counter() - t0, rows_f, final_eval,
                          trace_info)
            if method == "stride":
                write_json(bdir / "usage.json", usage)
            write_json(bdir / "result.json", res)
            rec.finish(res, pol, disc, usage if method == "stride" else None)
            bar.set_postfix_str(outcome(res))
            if method == "stride" and i == len(names) - 1:
                rec.traces.append({"behaviour": name, "trace": jax.device_get(trace_info)})
            setup.release(method, i, name)
    finally:
        bar.close()
    write_json(root / "results.json", {"method": method, "behaviours": rec.results})
    out = {"method": method, "behaviours": rec.results, "forgetting": rec.forgetting}
    if method == "stride":
        out.update(weights=rec.weights, traces=rec.traces, usage={"steps": rec.usage_steps, "usage": rec.usage_rows},
                   final_params=rec.snapshots[-1] if rec.snapshots else None,
                   final_composer=_final_composer_rows(setup, rec, names) if rec.finals else [])
    return out


def unfinished_runs(root) -> list[pathlib.Path]:
    """The behaviour directories under ``root`` (``<method>/<NN>_<behaviour>/``, any depth) that hold checkpoints
    but no ``result.json``: the runs a resume continues mid-way (where ``--resume-step`` applies)."""
    return sorted(p.parent for p in pathlib.Path(root).glob("**/checkpoints")
                  if re.fullmatch(r"\d\d_\w+", p.parent.name) and not (p.parent / "result.json").exists())
