"""Thesis chapter 2 end to end: dataset → expert priors → PPO with four reward settings → Table 2.6, Fig. 2.12.

``run(config, out_dir)`` does, writing everything under ``out_dir`` (``make train-reward``: runs/reward/):

0. ``config.json``: the config; a directory holding a started run is continued only with ``resume``, under
   the same config (:func:`open_experiment`);
1. ``dataset/``: the simulated operator population on the MJX excavator (:mod:`jaxprior.reward.operators`),
   one CSV per session plus ``index.csv``;
2. ``prior.npz``: the dynamics LSTM-VAE and the infraction VAE trained on ``n_train_experts`` expert sessions
   (§2.2.5: 5), with held-out losses in ``prior.json`` and the expert/novice separation of the other sessions
   (ROC AUC, Spearman, bootstrap CIs) in ``separation.json`` and its ROC / scatter plots (:func:`fit_priors`);
3. ``ppo/<setting>/seed<k>/``: PPO runs (:func:`jaxprior.core.driver.run_ppo`: metrics, TensorBoard,
   checkpoints, resume) for each reward setting of Table 2.6 — Task, Task+Dynamic, Task+Safety,
   Task+Dynamic+Safety — and seed;
4. ``table_2_6.csv|md``: the final policies' average torque %, power %, fuel-consumption rate (L/h), total
   infractions (mean ± s.d. over seeds) next to the expert ranges measured on our dataset;
   ``table_2_6_ci.csv``: the same with 95 % t-intervals; ``fig_2_12.png``: goal error, dynamic reward and safety
   reward over training (mean and range over seeds); ``report.md``, with the thesis' direction of Table 2.6
   tested setting by setting (:func:`direction_checks`), and every config key of the run (``config.*`` and the
   PPO env's ``env.*``, also in ``summary.json``; :func:`config_table`). ``separation.json`` records its config too.

The final-policy numbers of Table 2.6 come from an evaluation episode per world of the trained policy
(:class:`Evaluator`; its mode, or its sampled actions with ``eval_policy=sample``): the Table 2.1 running averages at the end of the episode (they are averages
since the start, as the thesis' simulator reports them) and the total infractions of the episode.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil
import time
from typing import Callable

import jax
import numpy as np

from jaxprior.core.config import field, to_dict
from jaxprior.core import parallel
from jaxprior.core.ppo import PPOConfig, make_train
from jaxprior.core.rollout import policy_rollout
from jaxprior.envs.excavator.events import COUNTERS
from jaxprior.reward.hook import SETTINGS, RewardPriorHook
from jaxprior.reward.kl_reward import RewardConfig
from jaxprior.reward.models import DynamicsVAEConfig, InfractionVAEConfig
from jaxprior.reward.stats import distance_to_range, t_interval, welch_interval

#: Table 2.6 rows: label -> env info key (value at the end of the evaluation episode). The thesis labels its fuel
#: row "in %", but its values (experts 3-5) are the L/h of Table 2.1's fuel-rate average: the engine module's
#: docstring (jaxprior/envs/excavator/engine.py, "How our features map onto Table 2.6's columns") gives why.
TABLE_ROWS = {
    "Avg. Torque (in %)": "engine_torque_avg_pct",
    "Avg. Power (in %)": "engine_avg_power_pct",
    "Avg. Fuel Consumption (in %)": "fuel_rate_avg_lph",
}
#: The thesis' Table 2.6 (Vortex simulator, 40 students; for reference beside ours, never mixed in).
THESIS_TABLE_2_6 = {
    "Avg. Torque (in %)": {"Expert": "24-34", "task": 51.73, "dynamic": 45.61, "safety": 51.28, "dynamic_safety": 46.44},
    "Avg. Power (in %)": {"Expert": "10-20", "task": 26.77, "dynamic": 22.63, "safety": 26.84, "dynamic_safety": 23.72},
    "Avg. Fuel Consumption (in %)": {"Expert": "3-5", "task": 5.77, "dynamic": 5.01, "safety": 5.71, "dynamic_safety": 5.12},
    "Total Infractions": {"Expert": "0", "task": 35, "dynamic": 18, "safety": 0, "dynamic_safety": 1},
}


@dataclasses.dataclass(frozen=True)
class RewardExperimentConfig:
    """The chapter-2 pipeline (presets in ``experiments/reward.py``)."""

    operators: int = field(40, doc="Simulated operator sessions in the dataset (thesis: 40 students).", low=2)
    dataset_seed: int = field(0, doc="Seed of the operator population.")
    calibration: str = field("thesis", doc="Operator population and excavator engine: thesis = calibrated to the "
                             "expert column of Table 2.6 (reward/operators.py), uncalibrated = the uncalibrated population and engine of "
                             "reward/operators.py.",
                             choices=("thesis", "uncalibrated"))
    n_train_experts: int = field(5, doc="Expert sessions used to train the priors (thesis: 5; the rest are held out).", low=1)
    prior_epochs: int = field(100, doc="Training epochs of both priors (thesis: 1000).", low=1)
    prior_batch_size: int = field(8, doc="Minibatch size of both priors (thesis: 8).", low=1)
    prior_lr: float = field(1e-4, doc="Adam step size of both priors (thesis: 1e-4).", low=0.0)
    prior_stride: int = field(1, doc="Use every k-th 32-step training window (1 = all, as the thesis).", low=1)
    settings: tuple[str, ...] = field(tuple(SETTINGS), doc="Reward settings of Table 2.6 to train: task, dynamic, safety, dynamic_safety.")
    dynamics: DynamicsVAEConfig = field(factory=DynamicsVAEConfig, doc="The dynamics LSTM-VAE (Fig. 2.3, Eq. 2.1).")
    infraction: InfractionVAEConfig = field(factory=InfractionVAEConfig, doc="The infraction VAE (Fig. 2.9, Eq. 2.4).")
    reward: RewardConfig = field(factory=RewardConfig, doc="How the priors' KL terms become rewards (Eq. 2.8, 2.9).")
    score_aggregate: str = field("total", doc="Session score from per-step rewards: total = sum of (R - 1), mean = mean R.",
                                 choices=("total", "mean"))
    bootstrap: int = field(1000, doc="Bootstrap resamples of the separation's 95 % intervals (0 = none).", low=0)
    goal_bonus: float = field(0.0, doc="Reward on the step that ends a PPO episode at the goal (ExcavatorConfig."
                              "goal_bonus; 0 = the thesis). 1/(1 - gamma) makes the goal absorbing: under our "
                              "normalised R_G, ending at the goal otherwise forfeits the rest of the episode's "
                              "reward.", low=0.0)
    goal_bonus_priors: bool = field(False, doc="Make the goal absorbing for the enabled prior terms too: the step that "
                                    "ends at the goal also pays goal_bonus x (w_D + w_S) (RewardPriorHook.goal_value; "
                                    "needs goal_bonus > 0). Without it, finishing forfeits the R_D, R_S an idle "
                                    "excavator keeps earning.")
    prior_weights: str = field("one", doc="w_D = w_S in R = R_G + w_D R_D + w_S R_S. one = Eq. 2.6 as printed. "
                               "start_distance = 1/||G - B_0|| (0.100 for the thesis' task): our R_G is Eq. 2.7 divided "
                               "by the start-goal distance (ExcavatorConfig.task_reward), which weakens the task term "
                               "against the prior terms by that factor; this weight restores Eq. 2.6's ratio "
                               "(a deviation in form, not in effect).",
                               choices=("one", "start_distance"))
    prior_weight_value: float = field(0.0, doc="w_D = w_S as a number, in place of prior_weights (issue #35's weight "
                                      "sweep: 0.03, 0.1, 0.3, 1); 0 = take them from prior_weights. Any value but 1 "
                                      "is a deviation from Eq. 2.6 (w_D = w_S = 1).", low=0.0)
    task_reward: str = field("normalised", doc="R_G of the PPO env (ExcavatorConfig.task_reward): normalised = "
                             "1 - d/d0 floored at -1 (a deviation: Eq. 2.7 divided by d0 = ||G - B_0|| plus a "
                             "constant), thesis = (1 - d)/d0, literal = 1 - d in metres, Eq. 2.7 as printed.",
                             choices=("normalised", "thesis", "literal"))
    frames_per_step: int = field(1, doc="60 Hz frames per PPO action (ExcavatorConfig.frames_per_step; 1 = 60 Hz, the "
                                 "thesis code: 5, a 12 Hz agent). The priors are fitted on the sessions resampled to "
                                 "the same rate (dataset.Session.at_rate), so their 32-step windows cover what the "
                                 "PPO hook's windows cover.", low=1)
    physics: str = field("auto", doc="Physics engine of the operator sessions and PPO (ExcavatorConfig.physics): "
                         "mujoco = MuJoCo's C engine, mjx = MJX (every figure before 2026-12-25), auto = mujoco "
                         "on a CPU backend; a run records the engine it resolved and resumes only under it.",
                         choices=("auto", "mjx", "mujoco"))
    seeds: tuple[int, ...] = field((0, 1), doc="PPO seeds per setting.")
    eval_envs: int = field(16, doc="Worlds in the evaluation of each final policy.", low=1)
    eval_policy: str = field("mode", doc="How the final policy acts in the Table 2.6 evaluation: mode = its "
                             "deterministic mean action (every world then runs the same episode from the fixed "
                             "start); sample = sampled actions, as in training (the thesis does not say which).",
                             choices=("mode", "sample"))
    num_devices: int = field(1, doc="Devices the PPO worlds are split over (0 = all visible devices, 1 = one device; "
                             "docs/multi_device.md); ppo.num_envs must be a multiple of it. On the CPU only one device "
                             "is accepted: the MJX excavator PPO deadlocks on 2 virtual CPU devices (check_devices).", low=0,
                             inert=True)
    ppo: PPOConfig = field(
        factory=lambda: PPOConfig(num_envs=64, rollout_length=32, total_env_steps=200_000, episode_length=280,
                                  num_minibatches=8, update_epochs=4, learning_rate=3e-4, gamma=0.99,
                                  policy_hidden=(64, 64), value_hidden=(64, 64), activation="elu", updates_per_chunk=5),
        doc="PPO of every policy (thesis: 2-layer MLP, ELU, lr 3e-4, 280-step episodes).",
    )

    def __post_init__(self):
        bad = [s for s in self.settings if s not in SETTINGS]
        if bad:
            raise ValueError(f"RewardExperimentConfig.settings: unknown {bad}; expected a subset of {sorted(SETTINGS)}")
        if self.goal_bonus_priors and not self.goal_bonus:
            raise ValueError("RewardExperimentConfig.goal_bonus_priors=true pays the prior terms' share of the goal "
                             "bonus and needs goal_bonus > 0 (e.g. 100 = 1/(1 - gamma))")


#: Env info entries the evaluation records at each world's first episode end.
EVAL_INFO = (*TABLE_ROWS.values(), *(f"total_{c}" for c in COUNTERS), "bucket_goal_distance", "success")


class Evaluator:
    """The Table 2.6 evaluation of the policies of one PPO object: one episode per world.

    ``sample=False``: the policy's mode (deterministic; with the thesis' fixed start every world runs the same
    episode). ``sample=True``: actions sampled from the policy as in training, one key per step drawn from the
    evaluation key, so the worlds' episodes differ and their averages are over a distribution. Holds one
    jitted :func:`~jaxprior.core.rollout.policy_rollout` per world count, so evaluating several seeds or
    settings that share the PPO object compiles it once.
    """

    def __init__(self, ppo, sample: bool = False):
        self.ppo = ppo
        self.sample = bool(sample)
        self.compiled: dict[int, Callable] = {}

    def rollout_fn(self, num_envs: int) -> Callable:
        """``(params, obs_stats, reset_key) -> {info key: (num_envs,)}`` at each world's first episode end."""
        if num_envs not in self.compiled:
            ppo, length = self.ppo, self.ppo.config.episode_length

            def final_info(params, stats, key):
                if self.sample:
                    act = lambda obs, k: ppo.act(params, stats, obs, k)  # noqa: E731  (as in training)
                    keys = jax.random.split(jax.random.fold_in(key, 1), length)
                else:
                    act, keys = (lambda obs, _key: ppo.act(params, stats, obs)), None  # noqa: E731  (the mode)
                return policy_rollout(act, ppo.env, key, num_envs=num_envs, steps=length, episode_length=length,
                                      action_keys=keys, final_info=EVAL_INFO)["final"]

            self.compiled[num_envs] = jax.jit(final_info)
        return self.compiled[num_envs]

    def evaluate(self, state, key, num_envs: int) -> dict:
        """Table 2.1 averages and infraction totals at each world's first episode end, averaged over worlds."""
        final = jax.device_get(self.rollout_fn(num_envs)(state.params, state.obs_stats, key))
        result = {k: float(np.mean(final[k])) for k in TABLE_ROWS.values()}
        result["total_infractions"] = float(np.mean(sum(final[f"total_{c}"] for c in COUNTERS)))
        result["final_goal_distance"] = float(np.mean(final["bucket_goal_distance"]))
        result["success_rate"] = float(np.mean(final["success"]))
        return result


def expert_ranges(dataset, ids, quantiles: tuple[float, float] = (0.0, 1.0)) -> dict:
    """The range over expert sessions of each Table 2.6 quantity at the session end (our dataset): the
    ``quantiles`` of the expert values, by default min-max; ``(0.25, 0.75)`` is the interquartile range, the
    "typical expert" (with tens of experts the min-max is set by the two most extreme sessions)."""
    lo_q, hi_q = quantiles
    if not 0.0 <= lo_q <= hi_q <= 1.0:
        raise ValueError(f"expert_ranges: quantiles must satisfy 0 <= lo <= hi <= 1, got {quantiles}")
    out = {}
    for label, key in TABLE_ROWS.items():
        vals = [float(dataset[i][key][-1]) for i in ids]
        out[label] = (float(np.quantile(vals, lo_q)), float(np.quantile(vals, hi_q)))
    totals = [sum(float(np.sum(dataset[i][c])) for c in COUNTERS) for i in ids]
    out["Total Infractions"] = (float(np.quantile(totals, lo_q)), float(np.quantile(totals, hi_q)))
    return out


#: The quantiles of :func:`expert_ranges` for the second "closer to the experts" measure of Table 2.6.
EXPERT_IQR = (0.25, 0.75)


def _fmt_range(lo_hi) -> str:
    lo, hi = lo_hi
    return f"{lo:.1f}-{hi:.1f}"


def write_table(path_csv: pathlib.Path, path_md: pathlib.Path, finals: dict, ranges: dict, settings,
                iqr: dict | None = None) -> None:
    """Table 2.6: ``path_csv`` (mean and s.d. over seeds, the columns of docs/results/ch2_cpu_table_2_6.csv),
    ``<path_csv stem>_ci.csv`` (mean and 95 % t-interval over seeds) and ``path_md`` (mean [95 % CI], with the
    success rate and the final goal distance below the thesis' rows; with ``iqr`` (:func:`expert_ranges` at
    :data:`EXPERT_IQR`) a column of the experts' interquartile range beside their min-max)."""
    rows, ci_rows = [], []
    for label, key in list(TABLE_ROWS.items()) + [("Total Infractions", "total_infractions")]:
        row = {"quantity": label, "expert_range_ours": _fmt_range(ranges[label])}
        ci = {"quantity": label}
        for s in settings:
            vals = np.asarray([f[key] for f in finals[s]])
            row[f"{s}_mean"] = float(vals.mean())
            row[f"{s}_std"] = float(vals.std())
            ci[f"{s}_mean"], ci[f"{s}_ci_lo"], ci[f"{s}_ci_hi"] = t_interval(vals)
        rows.append(row)
        ci_rows.append(ci)
    for table, path in ((rows, path_csv), (ci_rows, path_csv.with_name(path_csv.stem + "_ci.csv"))):
        cols = list(table[0])
        path.write_text(",".join(cols) + "\n" + "".join(",".join(str(r[c]) for c in cols) + "\n" for r in table))
    n_seeds = min(len(finals[s]) for s in settings)
    iqr_head = "Expert IQR (ours) | " if iqr else ""
    head = (f"| | Expert (ours) | {iqr_head}" + " | ".join(settings) + " | thesis (Expert / " + " / ".join(settings) + ") |\n")
    head += "|---" * (len(settings) + 3 + bool(iqr)) + "|\n"
    body = ""
    for r, c in zip(rows, ci_rows):
        th = THESIS_TABLE_2_6[r["quantity"]]
        thesis = " / ".join(str(th[k]) for k in ["Expert", *settings])
        cells = " | ".join(f"{c[f'{s}_mean']:.2f} [{c[f'{s}_ci_lo']:.2f}, {c[f'{s}_ci_hi']:.2f}]" for s in settings)
        iqr_cell = f"{_fmt_range(iqr[r['quantity']])} | " if iqr else ""
        body += f"| {r['quantity']} | {r['expert_range_ours']} | {iqr_cell}{cells} | {thesis} |\n"
    has = lambda key: all(key in f for s in settings for f in finals[s])  # noqa: E731
    no_range = "— | — | " if iqr else "— | "  # the expert columns of the rows below
    for label, key in (("Success rate (goal reached)", "success_rate"), ("Final goal distance (m)", "final_goal_distance")):
        if has(key):
            cells = " | ".join(f"{np.mean([f[key] for f in finals[s]]):.2f}" for s in settings)
            body += f"| {label} | {no_range}{cells} | — |\n"
    if has("success_rate"):
        seeds_ok = " | ".join(f"{sum(f['success_rate'] >= 0.5 for f in finals[s])}/{len(finals[s])}" for s in settings)
        body += f"| Seeds whose policy reaches the goal in ≥ half the worlds | {no_range}{seeds_ok} | — |\n"
    path_md.write_text(f"Mean [95 % t-interval] over {n_seeds} seeds.\n\n" + head + body)


def direction_checks(finals: dict, ranges: dict, range_name: str = "expert range", infractions: bool = True) -> list[dict]:
    """The thesis' direction of Table 2.6, each as a difference of seed means with a 95 % Welch interval.

    Fewer infractions than Task for Safety and Dynamic+Safety (``infractions``); torque, power and fuel
    closer to ``ranges`` than Task for Dynamic and Dynamic+Safety (closeness = distance to the nearest end of
    the range, 0 inside it; ``measure`` = "distance to the ``range_name``"). ``holds`` is True when the whole
    interval is on the thesis' side, False when the whole interval is on the other side, None when it
    contains 0 (:func:`welch_interval`).
    """

    checks = []
    plan = [("Total Infractions", "total_infractions", s, None) for s in ("safety", "dynamic_safety")] if infractions else []
    plan += [(label, key, s, label) for label, key in TABLE_ROWS.items() for s in ("dynamic", "dynamic_safety")]
    for label, key, setting, range_label in plan:
        if setting not in finals or "task" not in finals:
            continue
        a = np.asarray([f[key] for f in finals[setting]], np.float64)
        b = np.asarray([f[key] for f in finals["task"]], np.float64)
        if range_label is not None:
            a, b = distance_to_range(a, *ranges[range_label]), distance_to_range(b, *ranges[range_label])
        diff, lo, hi = welch_interval(a, b)
        checks.append({"quantity": label, "setting": setting,
                       "measure": f"distance to the {range_name}" if range_label else "value",
                       "setting_minus_task": diff, "ci": [lo, hi],
                       "holds": True if hi < 0 else (False if lo > 0 else None)})
    return checks


def plot_fig_2_12(curves: dict, path: pathlib.Path) -> None:
    """Fig. 2.12 (ours): per panel, one line per reward setting (the mean over its seeds) against env steps; a
    band (min-max over seeds) only where a setting has several seeds. The title names the settings and seeds
    actually drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("prior/goal_distance", "goal error", "distance to the goal (m, lower is better)"),
              ("prior/dynamic_reward", "dynamic reward R_D", "R_D per step (batch mean)"),
              ("prior/safety_reward", "safety reward R_S", "R_S per step (batch mean)")]
    seeds = sorted({len(runs) for runs in curves.values()})
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, (key, title, ylabel) in zip(axes, panels):
        for setting, runs in curves.items():
            steps = np.asarray(runs[0]["env_steps"])
            ys = np.stack([np.asarray(r[key]) for r in runs])
            (line,) = ax.plot(steps, ys.mean(0), label=setting if len(runs) == 1 else f"{setting} (mean)")
            if len(runs) > 1:
                ax.fill_between(steps, ys.min(0), ys.max(0), alpha=0.2, color=line.get_color(),
                                label=f"{setting}: range over {len(runs)} seeds")
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7)
    n = len(curves)
    of_seeds = (f"{seeds[0]} seed{'s' if seeds[0] > 1 else ''} each" if len(seeds) == 1
                else f"{min(seeds)}-{max(seeds)} seeds")
    band = "; band = min-max over seeds" if max(seeds) > 1 else ""
    fig.suptitle(f"Fig. 2.12 (ours): training with {n} reward setting{'s' if n > 1 else ''} "
                 f"({', '.join(curves)}), {of_seeds}{band}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def progress_label(setting: str, seed: int) -> str:
    """The progress bar of the PPO sub-run of ``setting`` and ``seed`` (``reward dynamic_safety seed 1``)."""
    return f"reward {setting} seed {seed}"


#: What a started chapter run leaves in its directory (any one of them makes ``resume`` necessary). A
#: ``dataset/`` alone is not one: a dataset written there by ``jaxprior reward make-dataset`` is the run's input.
RUN_CONFIG = "config.json"
STARTED_MARKS = (RUN_CONFIG, "prior.npz", "ppo")


def check_population(data_dir: pathlib.Path, cfg: RewardExperimentConfig) -> None:
    """A simulated dataset already in ``data_dir`` (its ``operators.json``) must be the population ``cfg`` draws:
    operator count, seed, calibration name (none recorded: ``uncalibrated``) and, where recorded, the engine
    constants and operator parameter ranges of that calibration as the code has them now."""
    made = data_dir / "operators.json"
    if not (data_dir / "index.csv").exists() or not made.exists():
        return
    meta = json.loads(made.read_text())
    drawn = len(meta.get("params", {}).get("skill", []))
    if (drawn, meta.get("seed")) != (cfg.operators, cfg.dataset_seed):
        raise ValueError(
            f"{data_dir} holds a population of {drawn} operators with seed {meta.get('seed')}, but the config "
            f"asks for operators={cfg.operators}, dataset_seed={cfg.dataset_seed}; move that dataset away, "
            "or set operators/dataset_seed to match it")
    made_with = meta.get("calibration", "uncalibrated")  # datasets written before the calibration carry no name
    if made_with != cfg.calibration:
        raise ValueError(
            f"{data_dir} holds a population simulated with calibration={made_with}, but the config asks for "
            f"calibration={cfg.calibration}; move that dataset away (or write a new one with `jaxprior reward "
            f"make-dataset`), or set calibration={made_with} to use it")
    from jaxprior.reward import operators

    expected = {"engine": dataclasses.asdict(operators.engine_params(cfg.calibration)),
                "parameter_ranges": {k: list(v) for k, v in operators.parameter_ranges(cfg.calibration).items()}}
    for what, now in expected.items():
        recorded = meta.get(what)
        if recorded is None:
            continue
        changed = sorted(k for k in set(now) | set(recorded) if recorded.get(k) != now.get(k))
        if changed:
            raise ValueError(
                f"{data_dir} was simulated with calibration={made_with} under other {what.replace('_', ' ')} "
                f"({', '.join(f'{k}: {recorded.get(k)} there, {now.get(k)} now' for k in changed)}); move that "
                "dataset away and write a new one with `jaxprior reward make-dataset`")


def open_experiment(out_dir: str | pathlib.Path, cfg: RewardExperimentConfig, *, resume: bool) -> pathlib.Path:
    """Check ``out_dir`` for :func:`run` (the rule of :func:`jaxprior.core.driver.open_run`, for the whole chapter).

    A directory holding a started run (any of :data:`STARTED_MARKS`) needs ``resume``; ``resume`` needs one;
    a resumed run's ``config.json`` must hold ``cfg``. Each violation, and a path that is a file, raises
    :class:`~jaxprior.core.driver.RunDirError`. Writes ``config.json`` and returns the directory.
    """
    from jaxprior.core.config import ConfigMismatchError, compatible
    from jaxprior.core.driver import RunDirError

    out = pathlib.Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"run directory {out} is a file; expected a directory (or a path that does not exist)")
    started = [name for name in STARTED_MARKS if (out / name).exists()]
    if started and not resume:
        raise RunDirError(f"{out} already holds a started run ({', '.join(started)}); pass --resume to continue it, "
                          "or choose another --run-dir")
    if resume and not started:
        raise RunDirError(f"nothing to resume: {out} holds no started run; start the run without --resume")
    config = to_dict(cfg)
    if resume and (out / RUN_CONFIG).exists():
        saved = json.loads((out / RUN_CONFIG).read_text())
        saved.setdefault("physics", "mjx")  # every run before the C engine (2026-12-25) ran on MJX
        saved.setdefault("prior_weight_value", 0.0)  # runs before the key took their weight from prior_weights
        if saved["physics"] != config.get("physics", saved["physics"]):
            raise RunDirError(f"cannot resume {out}: it ran on physics={saved['physics']}, this call would run on "
                              f"physics={config['physics']}; pass physics={saved['physics']}")
        try:
            compatible(saved, cfg, where=str(out / RUN_CONFIG))
        except ConfigMismatchError as err:
            raise RunDirError(f"cannot resume {out} under another config: {err}; resume with the run's own config "
                              "(a key=value may change only its inert keys), or choose another --run-dir") from None
    out.mkdir(parents=True, exist_ok=True)
    (out / RUN_CONFIG).write_text(json.dumps(config, indent=2) + "\n")
    return out


def has_checkpoint(run_dir: pathlib.Path) -> bool:
    """Whether a PPO sub-run directory holds a checkpoint to resume from (else it starts fresh)."""
    from jaxprior.core.checkpoint import Checkpointer

    if not (run_dir / "checkpoints").is_dir():
        return False
    with Checkpointer(run_dir / "checkpoints", create=False) as ckpt:
        return ckpt.latest_step() is not None


def ppo_env_config(cfg: RewardExperimentConfig, env_config=None):
    """The excavator settings of the PPO env: ``env_config`` (default the thesis' task) with ``cfg.goal_bonus``,
    ``cfg.frames_per_step`` and ``cfg.task_reward`` (the PPO env's only: the operators' sessions are simulated at
    60 Hz without a bonus). Returns ``env_config`` itself when none is set."""
    from jaxprior.envs.excavator.env import ExcavatorConfig

    if not cfg.goal_bonus and cfg.frames_per_step == 1 and cfg.task_reward == "normalised" and cfg.physics == "auto":
        return env_config
    base = env_config if env_config is not None else ExcavatorConfig()
    changes = {"goal_bonus": cfg.goal_bonus} if cfg.goal_bonus else {}
    if cfg.physics != "auto":
        changes["physics"] = cfg.physics
    if cfg.task_reward != "normalised":
        changes["task_reward"] = cfg.task_reward
    if cfg.frames_per_step != 1:
        changes["frames_per_step"] = cfg.frames_per_step
    return dataclasses.replace(base, **changes)


def _dataset_env_config(cfg: RewardExperimentConfig):
    """The operator sessions' env settings: the thesis' task on ``cfg.physics`` (None: the default env)."""
    from jaxprior.envs.excavator.env import ExcavatorConfig

    return None if cfg.physics == "auto" else ExcavatorConfig(physics=cfg.physics)


def prior_weight(cfg: RewardExperimentConfig, env) -> float:
    """w_D = w_S on the PPO ``env``: ``cfg.prior_weight_value`` when set, else that of ``cfg.prior_weights``: 1, or
    1/``env.start_goal_distance``."""
    if cfg.prior_weight_value:
        return float(cfg.prior_weight_value)
    return 1.0 if cfg.prior_weights == "one" else 1.0 / env.start_goal_distance


def prior_hook(prior, cfg: RewardExperimentConfig, env, setting: str) -> RewardPriorHook:
    """The learned-reward hook of ``cfg`` on the PPO ``env``: the weights of :func:`prior_weight` and the
    prior terms' absorbing goal value from ``cfg.goal_bonus_priors``."""
    weight = prior_weight(cfg, env)
    return RewardPriorHook(prior, setting, dynamic_weight=weight, safety_weight=weight,
                           goal_value=cfg.goal_bonus if cfg.goal_bonus_priors else 0.0)


def check_devices(cfg: RewardExperimentConfig) -> None:
    """Refuses ``num_devices`` other than one device on the CPU (a one-line ``ValueError``): the MJX excavator
    PPO over 2 virtual CPU devices deadlocks. Both threads of XLA's 2-thread intra-op pool wait inside a batched
    Cholesky (LAPACK spotrf) for tasks queued on that same pool (gdb backtraces:
    docs/results/multi_device_reward_cpu_deadlock_20261225.md). The C engine (``physics=mujoco``) over several
    devices is untested. On GPUs the key works as in every trainer."""
    if jax.default_backend() != "cpu":
        return
    if cfg.num_devices > 1 or (cfg.num_devices == 0 and jax.device_count() > 1):
        raise ValueError(f"num_devices = {cfg.num_devices}: expected 1 on the CPU (the reward chapter's excavator PPO "
                         "deadlocks on 2 CPU devices: batched Cholesky calls wait on XLA's CPU thread pool; docs/multi_device.md); "
                         "several devices only on GPUs")


def run(cfg: RewardExperimentConfig, out_dir: str | pathlib.Path, *, resume: bool = False, show_progress: bool = True,
        env_config=None, resume_step: int | None = None) -> dict:
    """The whole chapter; returns the summary that ``report.md`` is written from.

    ``out_dir`` must not hold a started run unless ``resume`` (:func:`open_experiment`). A complete dataset in
    ``out_dir/dataset`` is used as it is. Resuming also reuses the priors when they were written, resumes every
    PPO sub-run from its newest checkpoint (a finished one is only evaluated again) and starts those that had none.
    ``resume_step`` (implies ``resume``) resumes every sub-run that holds checkpoint ``resume_step`` from it (its
    later checkpoints are discarded; training is deterministic, so a finished sub-run ends where it ended) and
    the others from their newest; when no sub-run holds it, :class:`~jaxprior.core.driver.RunDirError` lists
    the steps there are.
    """
    resume = resume or resume_step is not None
    from jaxprior.envs import cphysics

    # the engine is recorded resolved (auto -> mjx | mujoco), so a resume under another engine is refused
    cfg = dataclasses.replace(cfg, physics=cphysics.resolve(cfg.physics, "reward run"))
    check_devices(cfg)
    check_population(pathlib.Path(out_dir) / "dataset", cfg)  # before open_experiment writes anything
    parallel.check_batch(parallel.mesh_for(cfg.num_devices), "ppo.num_envs", cfg.ppo.num_envs)  # and this
    out = open_experiment(out_dir, cfg, resume=resume)
    from jaxprior.core.driver import runs_holding_step
    from jaxprior.core.driver import run_ppo
    from jaxprior.core.reporting import read_metrics
    from jaxprior.envs.excavator.env import ExcavatorEnv
    from jaxprior.reward import kl_reward, operators
    from jaxprior.reward.dataset import load_dataset

    t0 = time.perf_counter()
    timings = {}

    data_dir = out / "dataset"
    if (data_dir / "index.csv").exists():
        dataset = load_dataset(data_dir)
    else:
        dataset = operators.make_dataset(data_dir, operators=cfg.operators, seed=cfg.dataset_seed, progress=show_progress,
                                         calibration=cfg.calibration, env_config=_dataset_env_config(cfg))
    timings["dataset_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    prior, prior_info = fit_priors(dataset, cfg, out, show_progress=show_progress)
    timings["prior_s"] = time.perf_counter() - t1

    env = ExcavatorEnv(ppo_env_config(cfg, env_config), engine=operators.engine_params(cfg.calibration))  # the experts' engine
    finals: dict = {s: [] for s in cfg.settings}
    curves: dict = {s: [] for s in cfg.settings}
    t2 = time.perf_counter()
    ppo_train_s = 0.0  # every sub-run's training time over all calls (run_ppo's train_wall_s)
    # One hook and one PPO for every setting and seed: the setting's weights live in the hook state, so the
    # compiled PPO iteration (and the evaluation) is built once, not once per run.
    hook, weight = prior_hook(prior, cfg, env, cfg.settings[0]), prior_weight(cfg, env)
    mesh = parallel.mesh_for(cfg.num_devices)  # None for one device: the single-device program
    ppo = make_train(cfg.ppo, env, hooks=[hook], mesh=mesh)
    evaluator = Evaluator(ppo, sample=cfg.eval_policy == "sample")
    init = jax.jit(ppo.init)  # run_ppo places an initial state on the mesh
    sub_runs = [out / "ppo" / setting / f"seed{seed}" for setting in cfg.settings for seed in cfg.seeds]
    at_step = set(runs_holding_step(sub_runs, resume_step)) if resume_step is not None else set()
    for setting in cfg.settings:
        for seed in cfg.seeds:
            run_dir = out / "ppo" / setting / f"seed{seed}"
            sub_resume = resume and has_checkpoint(run_dir)
            fresh = None
            if not sub_resume:
                if run_dir.exists():  # stopped before its first checkpoint: its rows would be logged again
                    shutil.rmtree(run_dir)
                fresh = init(jax.random.PRNGKey(seed)).replace(hook_states=(hook.state_for(setting),))
            summary = run_ppo(ppo, run_dir=run_dir, seed=seed, config_dict={"setting": setting, "ppo": cfg.ppo},
                              resume=sub_resume, resume_step=resume_step if run_dir in at_step else None,
                              show_progress=show_progress, evaluate=False, initial_state=fresh,
                              desc=progress_label(setting, seed))
            ppo_train_s += summary["train_wall_s"]
            finals[setting].append(evaluator.evaluate(summary["state"], jax.random.PRNGKey(1000 + seed), cfg.eval_envs))
            rows = read_metrics(run_dir / "metrics.jsonl")
            curves[setting].append({k: [r[k] for r in rows] for k in ("env_steps", "prior/goal_distance",
                                                                        "prior/dynamic_reward", "prior/safety_reward")})
    timings["ppo_s"] = time.perf_counter() - t2
    timings["resumed"] = resume  # then the *_s above are this call's; ppo_train_s covers the earlier calls too
    timings["ppo_train_s"] = ppo_train_s

    ranges = expert_ranges(dataset, dataset.expert_ids)
    iqr = expert_ranges(dataset, dataset.expert_ids, EXPERT_IQR)
    write_table(out / "table_2_6.csv", out / "table_2_6.md", finals, ranges, cfg.settings, iqr)
    checks = direction_checks(finals, ranges) + direction_checks(finals, iqr, "expert IQR", infractions=False)
    plot_fig_2_12(curves, out / "fig_2_12.png")
    timings["total_s"] = time.perf_counter() - t0
    summary = {"config": to_dict(cfg), "env": to_dict(env.config), "dataset": {"sessions": len(dataset.ids), "experts": len(dataset.expert_ids)},
               "prior": prior_info, "finals": finals, "expert_ranges": ranges, "expert_iqr": iqr, "prior_weight": weight, "direction_checks": checks, "timings": timings,
               "device": jax.devices()[0].device_kind}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    _write_report(out, summary, cfg)
    return summary


PRIOR_FILES = ("prior.npz", "prior.json", "separation.json", "separation_roc.png", "separation_scatter.png")


def fit_priors(dataset, cfg: RewardExperimentConfig, out: pathlib.Path, *, show_progress: bool = True):
    """The priors stage (§2.2.5) into ``out``; returns ``(prior, prior_info)``.

    Trains both priors on ``cfg.n_train_experts`` experts drawn by :func:`~jaxprior.reward.dataset.split_experts`
    (split by session, i.e. by operator: one session per simulated operator), measures the separation of the
    held-out experts from every novice (:func:`~jaxprior.reward.kl_reward.evaluate_separation`, with
    ``cfg.bootstrap`` resamples) and writes ``prior.npz``, ``prior.json`` (split, losses, separation),
    ``separation.json`` (the separation with every held-out session's scores) and the ROC and scatter plots
    ``separation_roc.png`` / ``separation_scatter.png``. Files already there from a complete earlier fit
    (``prior.npz`` and ``prior.json``) are loaded instead; ``prior.npz`` is written last.

    The dataset's calibration (:func:`~jaxprior.reward.dataset.dataset_calibration`) must be ``cfg.calibration``, and so must that of a prior
    loaded from ``out``; it is recorded in ``prior.npz`` (read by ``reward score``) and ``prior.json``.
    """
    from jaxprior.reward import kl_reward
    from jaxprior.reward.dataset import dataset_calibration, split_experts

    prior_path = out / "prior.npz"
    made_with = dataset_calibration(dataset.directory)
    if made_with is not None and made_with != cfg.calibration:
        raise ValueError(
            f"the dataset in {dataset.directory} was simulated with calibration={made_with}, but the config asks "
            f"for calibration={cfg.calibration}; set calibration={made_with} to fit priors on it, or use a dataset of "
            f"that calibration")
    if prior_path.exists() and (out / "prior.json").exists():
        fitted_on = kl_reward.prior_calibration(prior_path)
        if fitted_on is not None and fitted_on != cfg.calibration:
            raise ValueError(
                f"{prior_path} was fitted on operators of calibration={fitted_on}, but the config asks for "
                f"calibration={cfg.calibration}; move it away to fit new priors, or set calibration={fitted_on}")
        rate = kl_reward.prior_frames_per_step(prior_path)
        if rate != cfg.frames_per_step:
            raise ValueError(
                f"{prior_path} was fitted on sessions at {rate} frame(s) per step, but the config asks for "
                f"frames_per_step={cfg.frames_per_step}; move it away to fit new priors, or set frames_per_step={rate}")
        return kl_reward.load_prior(prior_path), json.loads((out / "prior.json").read_text())
    if len(dataset.expert_ids) < cfg.n_train_experts + 1:
        raise ValueError(
            f"the dataset in {dataset.directory} has {len(dataset.expert_ids)} expert sessions (score > -25); "
            f"n_train_experts={cfg.n_train_experts} are needed for training and at least one more for evaluation"
        )
    out.mkdir(parents=True, exist_ok=True)
    split = split_experts(dataset, cfg.n_train_experts, seed=cfg.dataset_seed)
    dataset = dataset.at_rate(cfg.frames_per_step)  # the rows the PPO agent's hook will see
    if show_progress:
        print(f"priors: training on {len(split.train)} experts for {cfg.prior_epochs} epochs, then scoring "
              f"{len(split.evaluation)} held-out sessions", flush=True)
    prior, hist = kl_reward.fit_expert_prior(dataset, split, key=jax.random.PRNGKey(cfg.dataset_seed), epochs=cfg.prior_epochs,
                                             batch_size=cfg.prior_batch_size, lr=cfg.prior_lr, stride=cfg.prior_stride,
                                             dyn_config=cfg.dynamics, inf_config=cfg.infraction, reward_config=cfg.reward)
    sep = kl_reward.evaluate_separation(prior, dataset, split.evaluation, aggregate=cfg.score_aggregate,
                                        bootstrap=cfg.bootstrap, seed=cfg.dataset_seed)
    prior_info = {
        "calibration": made_with,
        "frames_per_step": cfg.frames_per_step,
        "train_experts": list(split.train),
        "heldout_experts": list(split.heldout),
        "novices": len(split.novices),
        "separation": {k: v for k, v in sep.items() if k != "predicted"},
        "final_losses": {name: {k: float(np.asarray(v)[-1]) for k, v in h.items() if len(np.asarray(v))}
                         for name, h in hist.items()},
    }
    heldout = {sid: {"expert": bool(dataset.index[sid].expert), "table_2_2_score": float(dataset.index[sid].score),
                     "steps": int(dataset.index[sid].steps), "learned": sep["predicted"][sid]}
               for sid in split.evaluation}
    (out / "separation.json").write_text(json.dumps({**prior_info["separation"], "sessions": heldout,
                                                     "config": to_dict(cfg)}, indent=1, default=float) + "\n")
    plot_separation(heldout, sep, out / "separation_roc.png", out / "separation_scatter.png")
    (out / "prior.json").write_text(json.dumps(prior_info, indent=2, default=float) + "\n")
    kl_reward.save_prior(prior_path, prior, calibration=made_with, frames_per_step=cfg.frames_per_step)  # last: a prior.npz means every file above is complete
    return prior, prior_info


def _roc_curve(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """False- and true-positive rates at every threshold, highest score first (ties stepped together)."""
    order = np.argsort(-scores, kind="mergesort")
    s, y = scores[order], labels[order]
    keep = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1]  # last index of each tied run
    tp, fp = np.cumsum(y)[keep], np.cumsum(~y)[keep]
    return np.r_[0.0, fp / max(1, (~y).sum())], np.r_[0.0, tp / max(1, y.sum())]


def plot_separation(sessions: dict, sep: dict, roc_path: pathlib.Path, scatter_path: pathlib.Path) -> None:
    """ROC curves of the three learned scores and a scatter of the combined score against Table 2.2's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ids = list(sessions)
    labels = np.array([sessions[i]["expert"] for i in ids], bool)
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    for kind, suffix in (("combined", ""), ("dynamic", "_dynamic"), ("safety", "_safety")):
        fpr, tpr = _roc_curve(np.array([sessions[i]["learned"][kind] for i in ids]), labels)
        ci = sep.get(f"roc_auc{suffix}_ci")
        extra = f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else ""
        ax.step(fpr, tpr, where="post", label=f"{kind}: AUC {sep[f'roc_auc{suffix}']:.2f}{extra}")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8, label="chance (AUC 0.5)")
    ax.set_xlabel("false-positive rate (novices)")
    ax.set_ylabel("true-positive rate (experts)")
    ax.set_title(f"held-out: {sep['n_expert']} experts, {sep['n_novice']} novices", fontsize=9)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(roc_path, dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    x = np.array([sessions[i]["table_2_2_score"] for i in ids])
    yv = np.array([sessions[i]["learned"]["combined"] for i in ids])
    ax.scatter(x[~labels], yv[~labels], s=12, c="tab:red", label="novice")
    ax.scatter(x[labels], yv[labels], s=12, c="tab:blue", label="expert")
    ax.axvline(-25, color="k", lw=0.6, ls="--", label="expert threshold (score > -25)")
    ax.set_xlabel("Table 2.2 score")
    ax.set_ylabel(f"learned score ({sep['aggregate']})")
    ax.set_title(f"Spearman {sep['spearman']:.2f}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(scatter_path, dpi=110)
    plt.close(fig)


def _write_report(out: pathlib.Path, s: dict, cfg: RewardExperimentConfig) -> None:
    sep = s["prior"]["separation"]

    def ci(key):
        v = sep.get(key)
        return f" [{v[0]:.3f}, {v[1]:.3f}]" if v else ""

    lines = [
        "| score | aggregate | ROC AUC [95 % CI] | Spearman with Table 2.2 [95 % CI] |",
        "|---|---|---|---|",
    ]
    for agg, st in sep.get("by_aggregate", {}).items():
        for kind, suffix in (("combined", ""), ("dynamic", "_dynamic"), ("safety", "_safety")):
            a = st.get(f"roc_auc{suffix}_ci")
            r = st.get(f"spearman{suffix}_ci")
            lines.append(f"| {kind} | {agg}{' (default)' if agg == sep.get('aggregate') else ''} | "
                         f"{st[f'roc_auc{suffix}']:.3f}" + (f" [{a[0]:.3f}, {a[1]:.3f}]" if a else "") +
                         f" | {st[f'spearman{suffix}']:.3f}" + (f" [{r[0]:.3f}, {r[1]:.3f}]" if r else "") + " |")
    checks = s.get("direction_checks", [])
    verdict = {True: "yes", False: "no (the opposite)", None: "not resolved (CI contains 0)"}
    direction = "".join(
        f"| {c['quantity']} ({c['measure']}) | {c['setting']} | {c['setting_minus_task']:+.2f} "
        f"[{c['ci'][0]:+.2f}, {c['ci'][1]:+.2f}] | {verdict[c['holds']]} |\n" for c in checks)
    text = (
        "# Chapter 2 — reward prior from expert demonstrations (our run)\n\n"
        f"Device: {s['device']}; total {s['timings']['total_s']:.0f} s "
        f"(dataset {s['timings']['dataset_s']:.0f} s, priors {s['timings']['prior_s']:.0f} s, PPO {s['timings']['ppo_s']:.0f} s)"
        + (f" in this resumed call; PPO training over every call {s['timings']['ppo_train_s']:.0f} s"
           if s['timings'].get('resumed') else "") + ".\n\n"
        f"Dataset: {s['dataset']['sessions']} simulated operator sessions on the MJX excavator, "
        f"{s['dataset']['experts']} experts (score > -25). Priors trained on {len(s['prior']['train_experts'])} experts "
        f"for {cfg.prior_epochs} epochs.\n\n"
        f"## Expert/novice separation on held-out sessions ({sep.get('n_expert')} experts, {sep.get('n_novice')} novices)\n\n"
        f"ROC AUC {sep.get('roc_auc', float('nan')):.3f}{ci('roc_auc_ci')} (dynamic {sep.get('roc_auc_dynamic', float('nan')):.3f}"
        f"{ci('roc_auc_dynamic_ci')}, safety {sep.get('roc_auc_safety', float('nan')):.3f}{ci('roc_auc_safety_ci')}); "
        f"Spearman {sep.get('spearman', float('nan')):.3f}{ci('spearman_ci')}.\n\n"
        + "\n".join(lines) + "\n\n"
        "![ROC](separation_roc.png) ![scatter](separation_scatter.png)\n\n"
        f"## Table 2.6 (ours over seeds {list(cfg.seeds)}; thesis values in the last column)\n\n"
        f"Each final policy: one episode in each of {cfg.eval_envs} worlds, acting by its "
        + ("sampled actions (eval_policy=sample)" if cfg.eval_policy == "sample" else "mode (eval_policy=mode)")
        + f"; the agent acts every {cfg.frames_per_step} frame(s) of 60 Hz for {cfg.ppo.episode_length} steps at most; "
        + f"prior weights w_D = w_S = {s.get('prior_weight', 1.0):.4g} ({'prior_weight_value' if cfg.prior_weight_value else cfg.prior_weights}).\n\n"
        + (out / "table_2_6.md").read_text()
        + ("\n## The thesis' direction (setting − Task, mean over seeds, 95 % Welch interval)\n\n"
           "| quantity | setting | setting − task | thesis' direction shown? |\n|---|---|---|---|\n" + direction
           if direction else "")
        + "\n## Fig. 2.12\n\n![fig 2.12](fig_2_12.png)\n"
        + config_table(s)
    )
    (out / "report.md").write_text(text)


def config_table(summary: dict) -> str:
    """The ``## Config`` section of ``report.md``: every key the run was made with, one row each (the
    experiment's ``config.*`` and the PPO env's ``env.*``, from ``summary.json``), so that a report can be
    compared key by key with a preset (``scripts/ch2/config_diff.py``)."""
    from jaxprior.core.config import flatten

    flat = flatten({k: summary[k] for k in ("config", "env") if k in summary})
    rows = "".join(f"| `{key}` | `{json.dumps(value)}` |\n" for key, value in flat.items())
    return "\n## Config\n\nEvery key of this run (`summary.json`: `config`, `env`).\n\n| key | value |\n|---|---|\n" + rows
