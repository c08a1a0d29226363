"""``make demo``: every part of jaxprior end to end at its smallest honest size, in ``runs/demo/report.md``.

Sections (each computed for real, nothing canned; each says what it shows and what it does not):

1. the core PPO (``experiments.ppo`` preset ``cpu``) learning Brax ``inverted_pendulum``, with its
   learning curve;
2. the VQ codebook growing slices continually (thesis §4.3.2/§4.4): fit slice 1 on one data cluster
   set by EMA, freeze it, grow slice 2 and fit it on new data; the first slice stays bit-identical;
3. the transformer's KV-cached decoding against the full causal pass;
4. chapter 2 (reward prior) through ``reward train`` at preset ``demo``: simulated operators on the MJX
   excavator, both priors, the KL rewards inside the compiled PPO, Table 2.6;
5. chapter 3 (DART) through ``dart train`` at preset ``demo`` on Pong: collection through the emulator's
   host callbacks, tokenizer, world model, actor-critic in imagination, one (capped, flagged) test game;
6. chapter 4 (STRIDE) through ``stride train`` at preset ``demo`` on the pure-JAX style toy env: the
   curriculum with a growing codebook, the frozen check, the speed-up table and the reuse matrix.

The chapter sections run each chapter's own pipeline into ``runs/demo/<chapter>/`` (with its own
``report.md``) at sizes far below those at which the thesis' claims are measured (docs/results/).

The demo's directory follows the rule of every train verb (:func:`prepare_out`): a demo starts only in a new or
empty directory; ``--resume`` continues an interrupted demo there (finished sections are kept, the interrupted
one continues from its checkpoints), and ``--force`` replaces an earlier demo, only one the demo wrote itself.
"""

from __future__ import annotations

import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np


def _phase(show_progress: bool, text: str) -> None:
    """One line naming the phase that starts (the demo's long waits are compilations; a bar, where there is one,
    or :class:`~jaxprior.core.reporting.PhaseLines` then counts the training)."""
    if show_progress:
        print(f"demo: {text}", flush=True)


def _ppo_figure(run_dir: pathlib.Path, png: pathlib.Path, env: str) -> pathlib.Path:
    """The PPO section's learning curve: return, value loss and entropy of every iteration against env steps."""
    from jaxprior.core.reporting import plot_metrics

    return plot_metrics(run_dir / "metrics.jsonl", ["episode_return", "value_loss", "entropy"], png,
                        title=f"PPO on Brax {env} (preset cpu): batch means per PPO iteration", x="env_steps")


def _ppo_section(out: pathlib.Path, show_progress: bool) -> tuple[str, dict]:
    import experiments
    from jaxprior.brax_ppo.experiment import build_ppo
    from jaxprior.core.driver import run_ppo

    cfg = experiments.get("ppo", "cpu")
    run_dir = out / "ppo"
    resume = _continue(run_dir)
    _phase(show_progress, f"core: PPO on Brax {cfg.env}: compiling, training, then a compiled evaluation")
    summary = run_ppo(build_ppo(cfg), run_dir=run_dir, seed=cfg.seed, config_dict=cfg, show_progress=show_progress,
                      resume=resume)
    summary.pop("state")
    png = _ppo_figure(run_dir, out / "ppo_learning_curve.png", cfg.env)
    ev = summary["eval"]
    text = (
        "## 1. Core PPO on Brax `inverted_pendulum`\n\n"
        f"Preset `cpu`: {cfg.ppo.num_envs} worlds, {summary['env_steps']:,} env steps, "
        f"{summary['updates']} PPO iterations compiled in chunks of {cfg.ppo.updates_per_chunk}.\n\n"
        f"* wall-clock {summary['wall_s']:.1f} s including compilation "
        f"({summary['env_steps_per_s']:,.0f} env steps/s overall) on {jax.devices()[0].device_kind}\n"
        f"* deterministic evaluation over {cfg.ppo.eval_envs} episodes: return "
        f"**{ev['eval_return']:.1f}** ± {ev['eval_return_std']:.1f} (maximum 1000)\n\n"
        f"![learning curve]({png.name})\n\n"
        f"Metrics: `{run_dir}/metrics.csv`, TensorBoard: `{run_dir}/tb`, checkpoints: `{run_dir}/checkpoints`.\n"
    )
    return text, {"ppo": {k: v for k, v in summary.items() if k != "last"}}


def _vq_figure(data_a, data_b, codes, slice_id, loss_a, loss_b, png: pathlib.Path) -> pathlib.Path:
    """The VQ section's figure: the two behaviours' 2-D data with each slice's codes, and the commitment loss
    of each EMA fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].scatter(*data_a.T, s=2, alpha=0.3, label="behaviour A data")
    ax[0].scatter(*data_b.T, s=2, alpha=0.3, label="behaviour B data")
    ax[0].scatter(*codes[slice_id == 0].T, marker="x", s=60, c="k", label="slice 1 codes (frozen)")
    ax[0].scatter(*codes[slice_id == 1].T, marker="+", s=80, c="r", label="slice 2 codes (new)")
    ax[0].legend(fontsize=7)
    ax[0].set_title("codebook after two behaviours")
    ax[0].set_xlabel("data dimension 1")
    ax[0].set_ylabel("data dimension 2")
    ax[1].plot(loss_a, label="fit slice 1 on A")
    ax[1].plot(loss_b, label="fit slice 2 on A+B (slice 1 frozen)")
    ax[1].set_title("commitment loss of each EMA fit")
    ax[1].set_xlabel("EMA step")
    ax[1].set_ylabel("commitment loss (Eq. 4.3)")
    ax[1].set_yscale("log")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def _vq_section(out: pathlib.Path) -> tuple[str, dict]:
    from jaxprior.core import vq

    key = jax.random.PRNGKey(0)
    k_init, k_a, k_b, k_g1, k_g2 = jax.random.split(key, 5)
    centres_a = jnp.array([[-2.0, 2.0], [-2.0, -2.0], [-3.0, 0.0]])
    centres_b = jnp.array([[2.5, 2.0], [2.5, -2.0], [3.5, 0.0]])

    def sample(k, centres, n=2048):
        kc, kn = jax.random.split(k)
        idx = jax.random.randint(kc, (n,), 0, centres.shape[0])
        return centres[idx] + 0.35 * jax.random.normal(kn, (n, 2))

    data_a, data_b = sample(k_a, centres_a), sample(k_b, centres_b)
    cb = vq.init(k_init, 32, 2, metric="euclidean", decay=0.9, max_slices=2)
    cb = vq.grow(cb, k_g1, 8, init_vectors=data_a[:8])

    @jax.jit
    def fit(cb, data):
        def step(cb, _):
            q = vq.quantize(cb, data)
            return vq.ema_update(cb, data, q.indices), q.commitment_loss

        return jax.lax.scan(step, cb, None, length=60)

    cb, loss_a = fit(cb, data_a)
    slice1 = np.asarray(cb.codes[:8]).copy()
    cb = vq.freeze(cb, 0)
    cb = vq.grow(cb, k_g2, 8, init_vectors=data_b[:8])
    cb, loss_b = fit(cb, jnp.concatenate([data_a, data_b]))
    unchanged = bool(np.array_equal(slice1, np.asarray(cb.codes[:8])))
    q_a, q_b = vq.quantize(cb, data_a), vq.quantize(cb, data_b)
    share_a = float(np.mean(np.asarray(cb.slice_id)[np.asarray(q_a.indices)] == 0))
    share_b = float(np.mean(np.asarray(cb.slice_id)[np.asarray(q_b.indices)] == 1))

    png = _vq_figure(np.asarray(data_a), np.asarray(data_b), np.asarray(cb.codes), np.asarray(cb.slice_id),
                     np.asarray(loss_a), np.asarray(loss_b), out / "vq_growing_codebook.png")
    figures = {
        "commitment_loss_slice1_end": float(loss_a[-1]),
        "commitment_loss_slice2_end": float(loss_b[-1]),
        "slice1_bit_identical_after_growth": unchanged,
        "behaviour_A_mapped_to_slice1": share_a,
        "behaviour_B_mapped_to_slice2": share_b,
        "perplexity": float(q_a.perplexity),
    }
    text = (
        "## 2. Growing VQ codebook (thesis §4.3.2, §4.4)\n\n"
        "A 32-code book (preallocated) grows a slice of 8 codes per behaviour. Slice 1 is fitted by EMA to\n"
        "behaviour A's data, frozen, then slice 2 is added and fitted while A and B data both arrive.\n\n"
        f"* slice 1 bit-identical after growing and fitting slice 2: **{unchanged}**\n"
        f"* commitment loss at the end of each phase: {figures['commitment_loss_slice1_end']:.3f}, "
        f"{figures['commitment_loss_slice2_end']:.3f}\n"
        f"* behaviour A quantised into slice 1: {share_a:.1%}; behaviour B into slice 2: {share_b:.1%}\n\n"
        f"![codebook]({png.name})\n"
    )
    return text, {"vq": figures}


def _transformer_section() -> tuple[str, dict]:
    from jaxprior.core.transformer import CausalTransformer, TransformerConfig

    cfg = TransformerConfig(embed_dim=64, num_layers=2, num_heads=4, max_len=34, dropout=0.0)
    model = CausalTransformer(cfg)
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 34, 64))
    params = model.init(jax.random.PRNGKey(1), x)
    full = model.apply(params, x)
    cache = model.init_cache(2)
    y0, cache = model.apply(params, x[:, :17], cache, method=CausalTransformer.decode)
    outs = [y0]
    for t in range(17, 34):
        y, cache = model.apply(params, x[:, t : t + 1], cache, method=CausalTransformer.decode)
        outs.append(y)
    err = float(jnp.max(jnp.abs(jnp.concatenate(outs, axis=1) - full)))
    text = (
        "## 3. Transformer KV cache\n\n"
        "A 2-layer causal transformer over 2 × 17 tokens (one DART step is 16 observation tokens + 1 action\n"
        "token): prefill of the first step, then token-by-token decoding of the second through the KV cache.\n\n"
        f"* max |cached − full forward| = **{err:.2e}** (float32)\n"
    )
    return text, {"transformer": {"kv_cache_max_abs_error": err}}


def _continue(run_dir: pathlib.Path, started: bool | None = None) -> bool:
    """Whether the demo's section continues its run in ``run_dir`` (``resume=True``): when the directory holds a
    checkpoint (or, for ``started``, what the section's pipeline counts as a started run). Otherwise whatever a
    section interrupted before its first checkpoint left there is removed, so that the section starts its run
    over. ``run_dir`` is one of the demo's own sub-directories: :func:`prepare_out` let the demo start only in a
    new or empty directory, or resume one holding the demo's manifest."""
    import shutil

    from jaxprior.core.driver import checkpoint_roots

    if started is None:
        started = bool(checkpoint_roots(run_dir))
    if not started:
        shutil.rmtree(run_dir, ignore_errors=True)
    return started


def _reward_section(out: pathlib.Path, show_progress: bool) -> tuple[str, dict]:
    import experiments
    from jaxprior.reward.experiment import STARTED_MARKS, run

    cfg = experiments.get("reward", "demo")
    run_dir = out / "reward"
    resume = _continue(run_dir, any((run_dir / mark).exists() for mark in STARTED_MARKS))
    _phase(show_progress, "reward: operator sessions, the two priors, PPO per setting (each compiles first), "
           "then Table 2.6's evaluation")
    t0 = time.perf_counter()
    s = run(cfg, run_dir, show_progress=show_progress, resume=resume)
    wall = time.perf_counter() - t0
    sep = s["prior"]["separation"]
    rows = []
    for setting, finals in s["finals"].items():
        f = finals[0]
        rows.append(f"| {setting} | {f['total_infractions']:.1f} | {f['final_goal_distance']:.2f} | "
                    f"{f['engine_avg_power_pct']:.1f} |")
    text = (
        "## 4. Chapter 2: reward prior from expert demonstrations (preset `demo`)\n\n"
        f"`jaxprior reward train --preset demo` in {wall:.0f} s: {s['dataset']['sessions']} simulated operator "
        f"sessions on the MJX excavator ({s['dataset']['experts']} experts by Table 2.2), the dynamics LSTM-VAE "
        f"and the infraction VAE trained on {len(s['prior']['train_experts'])} experts for {cfg.prior_epochs} "
        f"epochs, then PPO for {cfg.ppo.total_env_steps:,} env steps per setting with the priors' KL terms as "
        "rewards inside the compiled loop.\n\n"
        f"* held-out sessions scored by the combined prior: {sep.get('n_expert', 0)} experts, "
        f"{sep.get('n_novice', 0)} novices, ROC AUC {sep.get('roc_auc', float('nan')):.2f}\n\n"
        "| setting | infractions | goal distance (m) | avg power (%) |\n|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        "**What it shows:** every phase of the chapter runs and writes its outputs (`reward/report.md`, "
        "`reward/table_2_6.md`, `reward/fig_2_12.png`, `reward/separation_roc.png`). **What it does not show:** "
        f"the chapter's claims. A handful of held-out sessions make the AUC a coin toss, and {cfg.ppo.num_updates} PPO updates per "
        f"setting learn nothing; the measured separation is in `docs/results/ch2_calibrated_separation.md` (the uncalibrated "
        "operators': `ch2_medium_separation.md`) and Table 2.6 in `docs/results/ch2_medium.md`.\n"
    )
    return text, {"reward": {"wall_s": wall, "separation": sep, "timings": s["timings"]}}


def _dart_section(out: pathlib.Path, show_progress: bool) -> tuple[str, dict]:
    import experiments
    from jaxprior.dart.experiment import evaluation_protocol, train

    cfg = experiments.get("dart", "demo")
    run_dir = out / "dart"
    resume = _continue(run_dir)
    _phase(show_progress, f"dart: {cfg.epochs} epochs on {cfg.game} (the first compiles every network), then one "
           "test game in the emulator")
    t0 = time.perf_counter()
    s = train(cfg, run_dir, show_progress=show_progress, resume=resume)
    s.pop("state")
    wall = time.perf_counter() - t0
    text = (
        f"## 5. Chapter 3: DART on {cfg.game} (preset `demo`)\n\n"
        f"`jaxprior dart train --preset demo --game {cfg.game}` in {wall:.0f} s: {s['env_steps']:,} agent steps "
        "collected from the real Atari emulator through host callbacks, the VQ-VAE tokenizer, the GPT world model "
        f"and the ViT actor-critic (CLS and MEM tokens) trained in imagination over {cfg.epochs} epochs; "
        f"one test game, protocol `{evaluation_protocol(cfg)}`: return {s['eval_mean']:.1f}.\n\n"
        "**What it shows:** the whole DART loop runs, with checkpoints, `dart/eval.csv` and `dart/report.md`. "
        f"**What it does not show:** a score. The test game is cut at {cfg.eval_max_frames:,} frames (the "
        "protocol allows 108,000), so `jaxprior metrics atari` refuses it without `--allow-capped`; "
        f"{s['env_steps']:,} agent steps teach nothing (the Atari 100k budget is 100,000).\n"
    )
    return text, {"dart": {"wall_s": wall, "eval_mean": s["eval_mean"], "protocol": evaluation_protocol(cfg),
                           "env_steps": s["env_steps"]}}


def _stride_section(out: pathlib.Path, show_progress: bool) -> tuple[str, dict]:
    import experiments
    from jaxprior.stride.experiment import train

    cfg = experiments.get("stride", "demo")
    run_dir = out / "stride"
    resume = _continue(run_dir)
    _phase(show_progress, f"stride: {len(cfg.behaviours)} behaviours one after the other (each compiles its PPO + "
           "AMP first), then the analyses")
    t0 = time.perf_counter()
    s = train(cfg, run_dir, show_progress=show_progress, preset="demo", resume=resume)
    wall = time.perf_counter() - t0
    frozen = [f["ok"] for f in s.get("frozen_check") or [] if f]
    speed = "; ".join(f"{r['behaviour']}: {r.get('stride_epochs')}" for r in s["speedup"])
    text = (
        "## 6. Chapter 4: STRIDE curriculum (preset `demo`)\n\n"
        f"`jaxprior stride train --preset demo` in {wall:.0f} s: behaviours {', '.join(s['behaviours'])} one after "
        f"the other (methods: {', '.join(s['methods'])}) on the pure-JAX style toy env (a stand-in for the MJX "
        "humanoid that compiles in seconds), with the AMP discriminator's style reward inside the compiled PPO.\n\n"
        f"* active codebook slices after each behaviour: {s.get('active_slices')}; earlier slots and slices "
        f"bit-identical after each new behaviour: **{all(frozen) if frozen else 'n/a'}**\n"
        f"* PPO updates to the success threshold (or the cap of {cfg.max_updates}): {speed}\n"
        f"* reuse matrix row Gini over the slots that exist when the row is learned: "
        f"{[round(g, 2) for g in s.get('reuse', {}).get('gini_existing', [])]}\n\n"
        "**What it shows:** the curriculum, the frozen check, the forgetting table, the reuse matrix and the "
        "skill trace are produced (`stride/report.md`). **What it does not show:** anything about the humanoid "
        "or the thesis' speed-ups: the baselines (AMP from scratch, a fine-tuned MLP) are not run here, and the "
        f"toy env and {cfg.max_updates} updates are far too small; `make train-stride` runs them, and docs/results/ch4_*.md "
        "holds the measured curricula.\n"
    )
    return text, {"stride": {"wall_s": wall, "frozen_ok": frozen, "speedup": s["speedup"]}}


def _core_sections(out: pathlib.Path, show_progress: bool) -> tuple[str, dict]:
    texts, figures = [], {}
    for what, build in (("", lambda: _ppo_section(out, show_progress)),
                        ("core: growing VQ codebook (compiling its EMA fit)", lambda: _vq_section(out)),
                        ("core: transformer KV cache (compiling the full and the cached pass)", _transformer_section)):
        if what:
            _phase(show_progress, what)
        text, fig = build()
        texts.append(text)
        figures.update(fig)
    return "\n".join(texts), figures


#: The demo's sections in order: name -> builder(out, show_progress) -> (markdown, figures).
SECTIONS = {
    "core": _core_sections,
    "reward": _reward_section,
    "dart": _dart_section,
    "stride": _stride_section,
}


#: The demo's manifest in its directory: the sections finished so far (their markdown and figures), so that
#: ``--resume`` keeps them, and the mark that the directory is a demo's (``--force`` replaces only such a one).
MANIFEST = "demo.json"
#: Every entry the demo writes at the top of its directory.
OWN_ENTRIES = (MANIFEST, "report.md", "figures.json", "ppo_learning_curve.png", "vq_growing_codebook.png",
               "ppo", "reward", "dart", "stride")


def _command(out: pathlib.Path, only: tuple[str, ...], option: str = "--resume") -> str:
    sections = f" --only {' '.join(only)}" if tuple(only) != tuple(SECTIONS) else ""
    return f"jaxprior demo --out {out}{sections} {option}"


def prepare_out(out: pathlib.Path, *, resume: bool = False, force: bool = False,
                only: tuple[str, ...] = tuple(SECTIONS)) -> dict:
    """Check the demo's directory ``out`` and return its manifest (the sections finished so far).

    A demo starts only in a new or empty directory, as every train verb's run does. A directory holding
    anything needs ``resume`` (continue the demo whose manifest is there) or ``force`` (replace that earlier
    demo: its own entries, :data:`OWN_ENTRIES`, are deleted). Every refusal is a
    :class:`~jaxprior.core.commands.UsageError` naming what was expected, raised before anything is written or
    deleted: a directory that is not a demo's (no manifest) is refused even with ``force``, so ``--out runs`` can
    never delete the runs of ``make train-*``.
    """
    import shutil

    from jaxprior.core.commands import UsageError

    if resume and force:
        raise UsageError("--resume and --force exclude each other: --resume continues the demo in --out, "
                         "--force replaces it")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file; expected a directory (or a path that does not exist yet)")
    there = sorted(entry.name for entry in out.iterdir()) if out.is_dir() else []
    manifest_path = out / MANIFEST
    manifest = None
    if manifest_path.is_file():
        try:
            manifest = json.loads(manifest_path.read_text())
        except (ValueError, UnicodeDecodeError):
            manifest = None
        if not isinstance(manifest, dict) or not isinstance(manifest.get("sections"), dict):
            raise UsageError(f"{manifest_path} is not a demo manifest (expected JSON with its finished "
                             "\"sections\"); choose another --out, new or empty")
    shown = ", ".join(there[:4]) + (f" and {len(there) - 4} more" if len(there) > 4 else "")
    if there and manifest is None:
        raise UsageError(f"--out {out} already holds {shown} and no demo ({MANIFEST}); the demo starts only in a "
                         "new or empty directory (it never replaces files it did not write): choose another --out")
    if there and not (resume or force):
        raise UsageError(f"--out {out} already holds a demo ({shown}); continue it with `{_command(out, only)}`, "
                         f"replace it with --force, or choose another --out, new or empty")
    if resume and not there:
        raise UsageError(f"nothing to resume: --out {out} holds no demo; start the demo without --resume")
    if force and there:
        foreign = [name for name in there if name not in OWN_ENTRIES]
        if foreign:
            raise UsageError(f"--force replaces only the demo's own files, but --out {out} also holds "
                             f"{', '.join(foreign[:4])}; move them away or choose another --out")
        for name in there:
            path = out / name
            shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
        manifest = None
    if manifest is None:
        manifest = {"sections": {}}
    out.mkdir(parents=True, exist_ok=True)
    _write_manifest(out, manifest)
    return manifest


def _write_manifest(out: pathlib.Path, manifest: dict) -> None:
    tmp = out / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, default=float) + "\n")
    tmp.replace(out / MANIFEST)  # atomic: a Ctrl-C never leaves half a manifest


def run_demo(out: pathlib.Path, *, show_progress: bool = True, only: tuple[str, ...] = tuple(SECTIONS),
             resume: bool = False, force: bool = False, sections: dict | None = None) -> int:
    """Run the sections named in ``only`` (default: all of :data:`SECTIONS`) and write ``out/report.md``.

    ``out`` is checked by :func:`prepare_out` (new or empty; ``resume`` continues, ``force`` replaces an earlier
    demo). Each finished section is recorded in the manifest at once, so a Ctrl-C loses at most the section it
    stopped (whose chapter run continues from its last checkpoint on ``--resume``); the interruption raises
    :class:`~jaxprior.core.driver.Interrupted` naming the command that continues. ``sections`` replaces
    :data:`SECTIONS` (tests).
    """
    from jaxprior.core.driver import Interrupted

    sections = SECTIONS if sections is None else sections
    unknown = [name for name in only if name not in sections]
    if unknown:
        raise ValueError(f"demo: unknown section(s) {unknown}; expected some of {list(sections)}")
    manifest = prepare_out(out, resume=resume, force=force, only=only)
    done = manifest["sections"]
    t0 = time.perf_counter()
    texts, figures, walls = [], {}, {}
    for i, name in enumerate(only):
        if name in done:
            print(f"demo: section {name} ({i + 1}/{len(only)}) finished earlier; kept", flush=True)
        else:
            print(f"demo: section {name} ({i + 1}/{len(only)})", flush=True)
            t = time.perf_counter()
            try:
                text, fig = sections[name](out, show_progress)
            except KeyboardInterrupt as e:
                kept = [n for n in only if n in done]
                inner = str(e).replace("; continue with --resume", "")  # the chapter's advice: ours follows
                inner = f" ({inner})" if inner else ""
                raise Interrupted(f"interrupted in section {name}{inner}; "
                                  f"{'sections ' + ', '.join(kept) + ' are kept' if kept else 'no section had finished'}"
                                  f"; continue the demo with `{_command(out, only)}`") from None
            done[name] = {"text": text, "figures": fig, "wall_s": time.perf_counter() - t}
            _write_manifest(out, manifest)
        texts.append(done[name]["text"])
        figures.update(done[name]["figures"])
        walls[name] = done[name]["wall_s"]
    figures["section_wall_s"] = walls
    skipped = [name for name in sections if name not in only]
    if skipped:
        texts.append(f"## Not run this time\n\nSections {', '.join(skipped)} (`jaxprior demo --only ...`).\n")
    head = (
        "# jaxprior demo report\n\n"
        f"Generated by `make demo` on {jax.devices()[0].device_kind} ({jax.device_count()} device(s)), "
        f"jax {jax.__version__}, in {sum(walls.values()):.0f} s "
        f"({', '.join(f'{k} {v:.0f} s' for k, v in walls.items())}"
        f"{'; resumed: a section that was interrupted counts only its last call' if resume else ''}).\n\n"
        "Each section runs the real code at its smallest honest size: it shows that the pieces run together and "
        "what they write, not the thesis' claims; those are measured, with seeds and intervals, in docs/results/.\n\n"
    )
    (out / "report.md").write_text(head + "\n".join(texts))
    (out / "figures.json").write_text(json.dumps(figures, indent=2, default=float) + "\n")
    print(f"demo report: {out / 'report.md'} ({time.perf_counter() - t0:.0f} s)")
    return 0
