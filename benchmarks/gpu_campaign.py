"""One resumable GPU campaign: numbered benchmark steps, each under its own time limit, walked over repeated calls.

A device call is at most 10 minutes and the machine keeps its disk only while it stays warm, so the work of
issue #38 (DART vs IRIS, humanoid vs Brax, physics, one STRIDE behaviour, one reward run) is cut into steps,
in order of value. Each call runs the next steps that are not done yet, within ``--budget`` seconds:

* every step runs as its own process (a fresh JAX, so one step's GPU memory and compile cache do not bias the
  next), in its own process group, killed at its limit (``min(limit, what is left of --budget)``);
* every step writes **one** record, ``<OUT>/campaign_<step>_<card>_<code>.json`` (``OUT``: ``--out``, else
  ``$OUT``, else ``benchmarks/results/campaign``): the command, return code, wall-clock, whether it was cut,
  the benchmark's own JSON record(s) and its log (the log's last 200 kB). One file per step, because a device
  call brings back at most 8 files;
* a step whose record for this card and this code exists (in ``OUT``, the state folder ``--state`` that lives
  on the machine's disk while it stays warm, or committed under ``benchmarks/results/``) is skipped, so
  repeated calls walk the list. ``code`` is a hash of the tracked sources (``jaxprior/``, ``benchmarks/``,
  ``experiments/`` ``*.py`` and ``*.sh``, excluding this campaign's records), so a record counts only for the code
  that made it; the git commit is recorded beside it when known (``git`` or ``$JAXPRIOR_COMMIT``). A step
  that ended at its limit counts as done (its partial record says so) unless it is ``resumable``: those
  (STRIDE's base behaviour, the reward run) continue from their checkpoints in the state folder at the next call;
* ``--list`` prints the steps and which are done; ``--only a1 b`` runs the named steps (ids or prefixes);
  ``--redo`` runs them even if done;
* ``--dry-run`` runs every step at a tiny size on the CPU (``JAX_PLATFORMS=cpu``) into a scratch folder:
  it shows that each command and its record work before device time is spent on them.

The steps (issue #38 point 3): ``a*`` DART's components against IRIS's (``benchmarks/dart_components.py``,
both decodes, float32 and bfloat16; IRIS's own PyTorch steps through ``.anchors/iris_bench.py`` when its
source travels in ``.anchors/iris/src``; nothing of IRIS is in the repository), ``b`` humanoid throughput
(``benchmarks/stride_humanoid.py``: our PPO + AMP + STRIDE, plain PPO and Brax's ``ppo.train`` at 4,096
worlds in one process), ``c*`` raw physics steps of the excavator and the humanoid at 1 / 256 / 4,096 / 32,768
worlds with MJX's JAX and Warp implementations (``benchmarks/mjx_impls.py``), ``d`` one STRIDE base behaviour
at ``paper`` (resumable), ``e`` ``reward train --preset paper`` with one setting and one seed (resumable).

Carried wheels (``.whl/``, ``benchmarks/README.md``) are installed into ``/tmp/site`` first when ``brax`` is
missing. Usage on the GPU machine::

    python3 benchmarks/gpu_campaign.py --budget 560          # next steps, results into $OUT
    python3 benchmarks/gpu_campaign.py --list
    python3 benchmarks/gpu_campaign.py --dry-run              # here, on the CPU
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import hashlib
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
STATE = pathlib.Path("/tmp/jaxprior_campaign")
LOG_KEEP = 200_000  # bytes of each step's log kept in its record
BF16 = ["--set", "tokenizer.dtype=bfloat16", "--set", "world_model.dtype=bfloat16", "--set", "policy.dtype=bfloat16"]
# the cpu preset cut further for the dry run: one short collection epoch, one timed call per step
DART_DRY = ["--preset", "cpu", "--steps", "1", "--fill-epochs", "1", "--set", "collect_steps=40"]
DART_GPU = ["--preset", "paper", "--steps", "3", "--fill-epochs", "1"]
# IRIS has no small size: the dry run only imports its models (with the gym stub of iris_bench.py) and builds one
IRIS_IMPORT = ("import sys, types; sys.path.insert(0, '.anchors/iris/src'); g = types.ModuleType('gym'); "
               "[setattr(g, n, object) for n in ('Env', 'Wrapper', 'ObservationWrapper', 'RewardWrapper', 'ActionWrapper')]; "
               "sys.modules['gym'] = g; from models.actor_critic import ActorCritic; "
               "print('IRIS actor-critic params', sum(p.numel() for p in ActorCritic(18).parameters()))")


@dataclasses.dataclass(frozen=True)
class Step:
    id: str
    title: str
    limit_s: int  # the step's own time limit on the GPU
    gpu: tuple  # argv after the interpreter (the {state} placeholder: the step's state folder)
    dry: tuple  # the same at a tiny size on the CPU
    resumable: bool = False  # cut at its limit -> not done; the next call continues from its checkpoints
    needs: str = ""  # a path (relative to the root) without which the step is recorded as unavailable
    min_s: int = 90  # not started with less than this left of the budget


def _dart(decode: str, bf16: bool) -> tuple[tuple, tuple]:
    extra = (BF16 if bf16 else []) + ["--decode", decode]
    return (("-m", "benchmarks.dart_components", *DART_GPU, *extra),
            ("-m", "benchmarks.dart_components", *DART_DRY, *extra))


STEPS = (
    Step("a1_iris", "IRIS's own PyTorch steps at its released config (anchor, TF32, LPIPS left out)", 150,
         (".anchors/iris_bench.py",), ("-c", IRIS_IMPORT), needs=".anchors/iris/src", min_s=60),
    Step("a2_dart_f32_sequential", "DART components, float32, decode=sequential", 330, *_dart("sequential", False)),
    Step("a3_dart_bf16_parallel", "DART components, bfloat16, decode=parallel", 330, *_dart("parallel", True)),
    Step("a4_dart_f32_parallel", "DART components, float32, decode=parallel", 330, *_dart("parallel", False)),
    Step("a5_dart_bf16_sequential", "DART components, bfloat16, decode=sequential", 330, *_dart("sequential", True)),
    Step("b_humanoid", "humanoid at 4,096 worlds: ours PPO+AMP+STRIDE, plain PPO, Brax ppo.train (one process)", 540,
         ("-m", "benchmarks.stride_humanoid", "--section", "throughput", "--num-envs", "4096", "--steps", "655360",
          "--updates-per-chunk", "10", "--brax-evals", "6"),
         ("-m", "benchmarks.stride_humanoid", "--section", "throughput", "--preset", "cpu", "--num-envs", "8",
          "--unroll", "4", "--minibatches", "2", "--epochs", "1", "--steps", "256", "--updates-per-chunk", "2",
          "--brax-evals", "4"), min_s=240),
    Step("c1_physics_mjx_jax", "excavator + humanoid mjx.step at 1/256/4096/32768 worlds, impl=jax", 300,
         ("-m", "benchmarks.mjx_impls", "--impl", "jax", "--worlds", "1", "256", "4096", "32768"),
         ("-m", "benchmarks.mjx_impls", "--impl", "jax", "--worlds", "1", "2", "--steps", "2", "--repeats", "1",
          "--models", "excavator")),
    Step("c2_physics_mjx_warp", "excavator + humanoid mjx.step at 1/256/4096/32768 worlds, impl=warp", 300,
         ("-m", "benchmarks.mjx_impls", "--impl", "warp", "--worlds", "1", "256", "4096", "32768"),
         ("-m", "benchmarks.mjx_impls", "--impl", "warp", "--worlds", "1", "2", "--steps", "2", "--repeats", "1",
          "--models", "excavator")),
    Step("d_stride_base_paper", "one STRIDE base behaviour (Run) at the paper preset, resumable", 560,
         ("-m", "jaxprior.cli", "stride", "train", "--preset", "paper", "--run-dir", "{state}/run", "--no-progress",
          "--json", "{resume}", "behaviours=Run", "methods=stride"),
         ("-m", "jaxprior.cli", "stride", "train", "--preset", "demo", "--run-dir", "{state}/run", "--no-progress",
          "--json", "{resume}", "behaviours=Run", "methods=stride", "max_updates=2", "min_updates=1"),
         resumable=True, min_s=120),
    Step("e_reward_paper", "reward train --preset paper, setting dynamic_safety, seed 0, resumable", 560,
         ("-m", "jaxprior.cli", "reward", "train", "--preset", "paper", "--run-dir", "{state}/run", "--no-progress",
          "--json", "{resume}", "settings=dynamic_safety", "seeds=0"),
         ("-m", "jaxprior.cli", "reward", "train", "--preset", "demo", "--run-dir", "{state}/run", "--no-progress",
          "--json", "{resume}", "settings=dynamic_safety", "seeds=0"),
         resumable=True, min_s=120),
)


def code_hash(root: pathlib.Path = ROOT) -> str:
    """12 hex digits of SHA-256 over the sources that make the figures (paths and bytes, sorted)."""
    h = hashlib.sha256()
    files = []
    for sub in ("jaxprior", "benchmarks", "experiments"):
        files += [p for p in (root / sub).rglob("*") if p.suffix in (".py", ".sh") and "__pycache__" not in p.parts]
    for p in sorted(files):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def git_commit(root: pathlib.Path = ROOT) -> str | None:
    if os.environ.get("JAXPRIOR_COMMIT"):
        return os.environ["JAXPRIOR_COMMIT"]
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def card_name(dry: bool) -> str:
    """The GPU's name from nvidia-smi (the driver never initialises a GPU backend itself: the steps need the
    card's memory), else ``cpu<cores>``; as a file tag (lower case, ``_`` for spaces)."""
    name = None
    if not dry and shutil.which("nvidia-smi"):
        out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True, text=True)
        name = out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else None
    return (name or f"cpu{os.cpu_count()}").replace(" ", "_").replace("/", "_").lower()


def record_name(step: Step, card: str, code: str) -> str:
    return f"campaign_{step.id}_{card}_{code}.json"


def find_record(step: Step, card: str, code: str, dirs) -> dict | None:
    for d in dirs:
        for p in pathlib.Path(d).glob(record_name(step, card, code)):
            try:
                return json.loads(p.read_text())
            except (OSError, ValueError):
                continue
    return None


def is_done(rec: dict | None, step: Step) -> bool:
    if rec is None:
        return False
    if rec.get("status") == "ok":
        return True
    return rec.get("status") in ("cut", "unavailable") and not step.resumable


def ensure_wheels(env: dict, log) -> None:
    """Install the carried ``.whl/`` wheels into /tmp/site once (when ``brax`` is not importable)."""
    wheels = sorted((ROOT / ".whl").glob("*.whl"))
    probe = subprocess.run([sys.executable, "-c", "import brax, mujoco.mjx"], env=env, capture_output=True)
    if probe.returncode == 0 or not wheels:
        return
    log(f"installing {len(wheels)} carried wheels into /tmp/site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile",
                    "--no-cache-dir", "--upgrade", "--target", "/tmp/site", *map(str, wheels)], check=False)


def run_step(step: Step, argv: list[str], limit: float, log_path: pathlib.Path, bench_out: pathlib.Path,
             env: dict) -> tuple[int, float, bool]:
    """Run ``python argv`` in its own process group under ``limit`` seconds, output to ``log_path`` and
    echoed; (return code, wall seconds, cut at the limit)."""
    env = dict(env, JAXPRIOR_BENCH_OUT=str(bench_out), PYTHONUNBUFFERED="1")
    t0 = time.monotonic()
    with open(log_path, "wb") as fh:
        proc = subprocess.Popen([sys.executable, *argv], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, start_new_session=True)
        cut = False
        os.set_blocking(proc.stdout.fileno(), False)
        try:
            cut = _pump(proc, fh, t0, limit)
        finally:  # interrupted (Ctrl-C, SIGTERM): the step's whole process group goes with the driver
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    rc = proc.returncode
    return (124 if cut else rc), time.monotonic() - t0, cut


def _pump(proc, fh, t0: float, limit: float) -> bool:
    """Copy the child's output to ``fh`` and stdout until it exits; kill its group at ``limit``. True if cut."""
    cut = False
    while True:
        chunk = proc.stdout.read()
        if chunk:
            fh.write(chunk)
            fh.flush()
            sys.stdout.write(chunk.decode(errors="replace"))
            sys.stdout.flush()
        if proc.poll() is not None:
            rest = proc.stdout.read() or b""
            fh.write(rest)
            sys.stdout.write(rest.decode(errors="replace"))
            break
        if time.monotonic() - t0 > limit and not cut:
            cut = True
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        time.sleep(0.2)
    return cut


def _sigterm(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None) -> int:
    signal.signal(signal.SIGTERM, _sigterm)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--list", action="store_true", help="print the steps and which are done, run nothing")
    p.add_argument("--dry-run", action="store_true", help="every step at a tiny size on the CPU, into a scratch folder")
    p.add_argument("--only", nargs="+", default=None, metavar="STEP", help="step ids or id prefixes (a, a2, b, ...)")
    p.add_argument("--redo", action="store_true", help="run the selected steps even if their record exists")
    p.add_argument("--budget", type=float, default=560.0, help="seconds for this call's steps (default 560)")
    p.add_argument("--out", default=None, help="records folder (default $OUT, else benchmarks/results/campaign)")
    p.add_argument("--state", default=None, help=f"state folder kept between calls (default {STATE}; dry run: a scratch one)")
    args = p.parse_args(argv)
    if args.budget <= 0:
        print(f"gpu_campaign: --budget must be > 0 seconds, got {args.budget}", file=sys.stderr)
        return 2
    steps = list(STEPS)
    if args.only:
        bad = [o for o in args.only if not any(s.id.startswith(o) for s in STEPS)]
        if bad:
            print(f"gpu_campaign: unknown step(s) {bad}; expected ids or prefixes of {[s.id for s in STEPS]}",
                  file=sys.stderr)
            return 2
        steps = [s for s in STEPS if any(s.id.startswith(o) for o in args.only)]

    scratch = tempfile.mkdtemp(prefix="campaign_dry_") if args.dry_run else None
    out = pathlib.Path(args.out or (scratch if args.dry_run else None) or os.environ.get("OUT") or RESULTS / "campaign")
    state = pathlib.Path(args.state or (pathlib.Path(scratch) / "state" if args.dry_run else STATE))
    card, code, commit = card_name(args.dry_run), code_hash(), git_commit()
    look_in = [out, state / "records", RESULTS, RESULTS / "campaign"]

    if args.list:
        print(f"card {card}, code {code}, commit {commit}")
        for i, s in enumerate(STEPS, 1):
            rec = find_record(s, card, code, look_in)
            mark = rec["status"] if rec else "todo"
            if rec and not is_done(rec, s):
                mark += " (resumes)"
            print(f"{i:2d}. {s.id:26s} {mark:16s} {s.limit_s:4d} s  {s.title}")
        return 0

    out.mkdir(parents=True, exist_ok=True)
    (state / "records").mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(x for x in ("/tmp/site", str(ROOT), env.get("PYTHONPATH", "")) if x)
    if args.dry_run:
        env["JAX_PLATFORMS"] = "cpu"
        env["DEV"] = "cpu"  # iris_bench.py
    t_start = time.monotonic()

    def log(msg: str) -> None:
        print(f"[campaign {time.strftime('%H:%M:%S')}] {msg}", flush=True)

    if not args.dry_run:  # the dry run uses this machine's environment as it is
        ensure_wheels(env, log)
    log(f"card {card}, code {code}, commit {commit}, budget {args.budget:.0f} s, records -> {out}")
    summary = []
    for s in steps:
        rec = find_record(s, card, code, look_in)
        if is_done(rec, s) and not args.redo:
            summary.append((s.id, "skip: " + rec["status"], 0.0))
            continue
        left = args.budget - (time.monotonic() - t_start)
        if left < (5 if args.dry_run else s.min_s):
            summary.append((s.id, f"not started ({left:.0f} s left)", 0.0))
            continue
        sdir = state / s.id
        sdir.mkdir(parents=True, exist_ok=True)
        bench_out = sdir / "bench"
        if bench_out.exists():
            shutil.rmtree(bench_out)
        bench_out.mkdir()
        resume = s.resumable and (sdir / "run").exists() and any((sdir / "run").iterdir())
        argv = [a.replace("{state}", str(sdir)) for a in (s.dry if args.dry_run else s.gpu)]
        argv = [("--resume" if resume else None) if a == "{resume}" else a for a in argv]
        argv = [a for a in argv if a is not None]
        record = {"step": s.id, "title": s.title, "card": card, "code": code, "commit": commit,
                  "dry_run": args.dry_run, "argv": argv, "resumed": bool(resume),
                  "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
        if s.needs and not (ROOT / s.needs).exists():
            record.update(status="unavailable", reason=f"{s.needs} is not in the tree (not carried)", rc=None,
                          wall_s=0.0, records=[], log="")
        else:
            limit = min(s.limit_s, left - 5)
            log(f"step {s.id}: {' '.join(argv)} (limit {limit:.0f} s)")
            log_path = sdir / "log.txt"
            rc, wall, cut = run_step(s, argv, limit, log_path, bench_out, env)
            text = log_path.read_bytes()
            results = []
            for j in sorted(bench_out.glob("*.json")):
                try:
                    results.append({"file": j.name, "record": json.loads(j.read_text())})
                except ValueError:
                    results.append({"file": j.name, "unreadable": True})
            if not results and s.id == "a1_iris":  # iris_bench.py prints its JSON object last
                blob = text.decode(errors="replace")
                i = blob.rfind("\n{")
                try:
                    results.append({"file": "stdout", "record": json.loads(blob[i + 1:] if i >= 0 else blob)})
                except ValueError:
                    pass
            status = "ok" if rc == 0 else ("cut" if cut else "failed")
            record.update(status=status, rc=rc, limit_s=limit, wall_s=wall, records=results,
                          log=text[-LOG_KEEP:].decode(errors="replace"), log_truncated=len(text) > LOG_KEEP)
        name = record_name(s, card, code)
        body = json.dumps(record, indent=1, default=str) + "\n"
        for d in (out, state / "records"):
            (d / (name + ".tmp")).write_text(body)
            os.replace(d / (name + ".tmp"), d / name)
        summary.append((s.id, record["status"], float(record.get("wall_s") or 0.0)))
        log(f"step {s.id}: {record['status']} (rc {record['rc']}, {record.get('wall_s', 0):.0f} s) -> {out / name}")
    print("\nstep                        status                      wall s")
    for sid, st, w in summary:
        print(f"{sid:27s} {st:27s} {w:7.0f}")
    if scratch:
        print(f"dry-run records in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
