"""Tests for jaxprior.core.config: documented frozen configs, dict/JSON round trips, CLI overrides, checks."""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Literal, Optional

import pytest

from jaxprior.core.config import (
    ConfigError,
    ConfigMismatchError,
    compatible,
    differences,
    resume_rules,
    describe,
    field,
    fields_without_doc,
    from_dict,
    load_json,
    override,
    save_json,
    to_dict,
    validate,
)


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    learning_rate: float = field(2.5e-4, doc="Adam step size.", low=0.0)
    clip_eps: float = field(0.2, doc="PPO ratio clip epsilon (Schulman et al. 2017).", low=0, high=1)
    num_epochs: int = field(4, doc="Update epochs per rollout.", low=1)
    normalize_adv: bool = field(True, doc="Standardise advantages per minibatch.")

    def __post_init__(self):
        validate(self)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    name: str = field("hopper", doc="Brax environment name.", choices=("hopper", "humanoid", "ant"))
    backend: Literal["mjx", "generalized", "spring"] = field("mjx", doc="Brax physics backend.")


@dataclasses.dataclass(frozen=True)
class Deep:
    depth: int = field(2, doc="Depth of the innermost config.", low=0)


@dataclasses.dataclass(frozen=True)
class Middle:
    deep: Deep = field(factory=Deep, doc="Innermost nesting level.")
    scale: float = field(1.0, doc="A scale.")


@dataclasses.dataclass(frozen=True)
class Extra:
    width: int = field(8, doc="Width of the optional head.", low=1)
    tag: str = field("head", doc="Name of the optional head.")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    num_envs: int = field(16, doc="Parallel environments.", low=1)
    seed: int = field(0, doc="Random seed.")
    total_steps: int = field(100_000, doc="Environment steps in total.", low=0)
    gamma: float = field(0.99, doc="Discount factor.", low=0, high=1)
    hidden: tuple[int, ...] = field((64, 64), doc="MLP hidden widths.", low=1)
    lr_schedule: tuple[int, float] = field((1000, 0.5), doc="Decay steps and factor.")
    anneal: bool = field(False, doc="Anneal the learning rate linearly.")
    opt: Optional[str] = field("adam", doc="Optimiser name, or none for plain SGD.", choices=("adam", "sgd"))
    max_grad_norm: float | None = field(None, doc="Global gradient-norm clip; none disables it.", low=0)
    mode: Literal["train", "eval"] = field("train", doc="What to run.")
    ppo: PPOConfig = field(factory=PPOConfig, doc="PPO hyper-parameters.")
    env: EnvConfig = field(factory=EnvConfig, doc="Environment settings.")
    middle: Middle = field(factory=Middle, doc="A two-level nested config.")
    extra: Optional[Extra] = field(None, doc="Optional head; none disables it.")

    def __post_init__(self):
        validate(self)


@dataclasses.dataclass(frozen=True)
class Undocumented:
    a: int = field(1, doc="Documented.")
    b: int = 2
    c: float = dataclasses.field(default=0.5)
    inner: Deep = dataclasses.field(default_factory=Deep)


@dataclasses.dataclass(frozen=True)
class HalfDocumentedInner:
    x: int = 1
    y: int = field(2, doc="Documented y.")


@dataclasses.dataclass(frozen=True)
class Outer:
    inner: HalfDocumentedInner = field(factory=HalfDocumentedInner, doc="Inner block.")
    maybe: Optional[HalfDocumentedInner] = field(None, doc="Optional inner block.")


@dataclasses.dataclass(frozen=True)
class Required:
    size: int = field(doc="A required size.", low=1)
    name: str = field("x", doc="A name.")


@dataclasses.dataclass(frozen=True)
class Unchecked:
    """No __post_init__: validate() is the only gate."""

    widths: tuple[int, ...] = field((4,), doc="Widths.", low=1)
    rate: float = field(0.1, doc="A rate.", low=0, high=1)


EXPECTED_DEFAULT_DICT = {
    "num_envs": 16,
    "seed": 0,
    "total_steps": 100000,
    "gamma": 0.99,
    "hidden": [64, 64],
    "lr_schedule": [1000, 0.5],
    "anneal": False,
    "opt": "adam",
    "max_grad_norm": None,
    "mode": "train",
    "ppo": {"learning_rate": 2.5e-4, "clip_eps": 0.2, "num_epochs": 4, "normalize_adv": True},
    "env": {"name": "hopper", "backend": "mjx"},
    "middle": {"deep": {"depth": 2}, "scale": 1.0},
    "extra": None,
}


def _err(fn, *args) -> str:
    with pytest.raises(ConfigError) as info:
        fn(*args)
    return str(info.value)


# -- declaration ----------------------------------------------------------------------------------


def test_field_requires_doc_and_single_default():
    with pytest.raises(TypeError, match="doc"):
        field(1, doc="")
    with pytest.raises(TypeError, match="doc"):
        field(1, doc="   ")
    with pytest.raises(TypeError, match="either default or factory"):
        field(1, doc="x", factory=int)
    with pytest.raises(TypeError, match="greater than"):
        field(1, doc="x", low=2, high=1)


def test_config_is_frozen_and_hashable():
    cfg = TrainConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.num_envs = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.ppo.learning_rate = 1.0  # type: ignore[misc]
    # Hashable (usable as a static jit argument), equal configs hash equal.
    assert hash(cfg) == hash(TrainConfig())
    assert {cfg: 1}[TrainConfig()] == 1


# -- dict / JSON ------------------------------------------------------------------------------------


def test_to_dict_matches_hand_written_dict_and_is_json():
    d = to_dict(TrainConfig())
    assert d == EXPECTED_DEFAULT_DICT
    assert json.loads(json.dumps(d)) == EXPECTED_DEFAULT_DICT


def test_from_dict_round_trip_non_default():
    cfg = TrainConfig(
        num_envs=3,
        hidden=(8,),
        lr_schedule=(5, 0.25),
        opt=None,
        max_grad_norm=0.5,
        mode="eval",
        ppo=PPOConfig(learning_rate=1e-3, clip_eps=0.1, num_epochs=2, normalize_adv=False),
        env=EnvConfig(name="ant", backend="spring"),
        middle=Middle(deep=Deep(depth=0), scale=2.0),
        extra=Extra(width=3, tag="aux"),
    )
    d = to_dict(cfg)
    back = from_dict(TrainConfig, json.loads(json.dumps(d)))
    assert back == cfg
    assert isinstance(back.hidden, tuple) and isinstance(back.lr_schedule, tuple)
    assert isinstance(back.extra, Extra) and back.extra.width == 3


def test_from_dict_partial_dict_keeps_defaults_and_converts_numbers():
    cfg = from_dict(TrainConfig, {"ppo": {"num_epochs": 8.0}, "gamma": 1, "total_steps": 1e6})
    assert cfg.ppo.num_epochs == 8 and type(cfg.ppo.num_epochs) is int
    assert cfg.gamma == 1.0 and type(cfg.gamma) is float
    assert cfg.total_steps == 1_000_000 and type(cfg.total_steps) is int
    assert cfg.ppo.learning_rate == 2.5e-4  # untouched default
    assert cfg.env == EnvConfig()


def test_from_dict_rejects_wrong_types():
    msg = _err(from_dict, TrainConfig, {"num_envs": "16"})
    assert "num_envs" in msg and "'16'" in msg and "int" in msg
    msg = _err(from_dict, TrainConfig, {"anneal": 1})
    assert "anneal" in msg and "bool" in msg
    msg = _err(from_dict, TrainConfig, {"num_envs": True})
    assert "num_envs" in msg and "int" in msg
    msg = _err(from_dict, TrainConfig, {"ppo": 3})
    assert "ppo" in msg and "PPOConfig" in msg
    msg = _err(from_dict, TrainConfig, {"ppo": {"num_epochs": 2.5}})
    assert "ppo.num_epochs" in msg and "2.5" in msg
    msg = _err(from_dict, TrainConfig, {"lr_schedule": [1, 2, 3]})
    assert "lr_schedule" in msg and "expected 2" in msg


def test_from_dict_required_field():
    assert from_dict(Required, {"size": 3}) == Required(size=3)
    msg = _err(from_dict, Required, {"name": "y"})
    assert "size" in msg and "required" in msg


def test_from_dict_unknown_nested_key_suggests():
    msg = _err(from_dict, TrainConfig, {"ppo": {"learnin_rate": 1e-3}})
    assert "'learnin_rate'" in msg
    assert "'ppo.learnin_rate'" in msg  # dotted path
    assert "learning_rate, clip_eps, num_epochs, normalize_adv" in msg  # allowed keys
    assert "did you mean 'ppo.learning_rate'" in msg
    msg = _err(from_dict, TrainConfig, {"middle": {"deep": {"dpth": 1}}})
    assert "'middle.deep.dpth'" in msg and "did you mean 'middle.deep.depth'" in msg


def test_save_load_json(tmp_path):
    cfg = override(TrainConfig(), ["hidden=32,16", "env.name=ant", "extra.width=5"])
    path = save_json(cfg, tmp_path / "sub" / "config.json")
    assert path.exists()
    assert json.loads(path.read_text()) == to_dict(cfg)
    assert load_json(TrainConfig, path) == cfg


# -- overrides ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "item, getter, expected",
    [
        ("num_envs=64", lambda c: c.num_envs, 64),
        ("total_steps=1e6", lambda c: c.total_steps, 1_000_000),
        ("total_steps=2_000", lambda c: c.total_steps, 2000),
        ("seed=-3", lambda c: c.seed, -3),
        ("gamma=0.5", lambda c: c.gamma, 0.5),
        ("gamma=1", lambda c: c.gamma, 1.0),
        ("ppo.learning_rate=3e-4", lambda c: c.ppo.learning_rate, 3e-4),
        ("anneal=true", lambda c: c.anneal, True),
        ("anneal=True", lambda c: c.anneal, True),
        ("anneal=1", lambda c: c.anneal, True),
        ("anneal=yes", lambda c: c.anneal, True),
        ("ppo.normalize_adv=false", lambda c: c.ppo.normalize_adv, False),
        ("ppo.normalize_adv=0", lambda c: c.ppo.normalize_adv, False),
        ("env.name=humanoid", lambda c: c.env.name, "humanoid"),
        ("env.name='ant'", lambda c: c.env.name, "ant"),
        ("env.backend=spring", lambda c: c.env.backend, "spring"),
        ("mode=eval", lambda c: c.mode, "eval"),
        ("hidden=(64,64)", lambda c: c.hidden, (64, 64)),
        ("hidden=128,256,32", lambda c: c.hidden, (128, 256, 32)),
        ("hidden=[1, 2]", lambda c: c.hidden, (1, 2)),
        ("hidden=(7,)", lambda c: c.hidden, (7,)),
        ("hidden=7", lambda c: c.hidden, (7,)),
        ("hidden=()", lambda c: c.hidden, ()),
        ("lr_schedule=(10,0.1)", lambda c: c.lr_schedule, (10, 0.1)),
        ("opt=none", lambda c: c.opt, None),
        ("opt=null", lambda c: c.opt, None),
        ("opt=sgd", lambda c: c.opt, "sgd"),
        ("max_grad_norm=0.5", lambda c: c.max_grad_norm, 0.5),
        ("max_grad_norm=None", lambda c: c.max_grad_norm, None),
        ("middle.deep.depth=7", lambda c: c.middle.deep.depth, 7),
        ("extra.width=4", lambda c: c.extra, Extra(width=4)),
        ("extra=none", lambda c: c.extra, None),
    ],
)
def test_override_each_type(item, getter, expected):
    base = TrainConfig(max_grad_norm=1.0)
    cfg = override(base, [item])
    got = getter(cfg)
    assert got == expected and type(got) is type(expected)
    # Only the named field changed: the rest equals the base config.
    key = item.split("=", 1)[0]
    flat_new, flat_old = _flatten(to_dict(cfg)), _flatten(to_dict(base))
    changed = {k for k in flat_old.keys() | flat_new.keys() if flat_old.get(k) != flat_new.get(k)}
    assert all(k.split(".")[0] == key.split(".")[0] for k in changed), changed
    assert base == TrainConfig(max_grad_norm=1.0)  # the input is not modified


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def test_override_several_in_order_and_optional_nested_from_defaults():
    cfg = override(TrainConfig(), ["num_envs=8", "num_envs=32", "extra.tag=aux", "extra.width=2", "ppo.clip_eps=0.3"])
    assert cfg.num_envs == 32
    assert cfg.extra == Extra(width=2, tag="aux")  # built from Extra() defaults, then both fields set
    assert cfg.ppo == PPOConfig(clip_eps=0.3)
    assert override(cfg, []) == cfg


@dataclasses.dataclass(frozen=True)
class Levels:
    num_down: int = field(2, doc="Down-samplings.", low=0)
    mult: tuple[int, ...] = field((1, 1, 1), doc="One width per level: num_down + 1 entries.", low=1)

    def __post_init__(self):
        validate(self)
        if len(self.mult) != self.num_down + 1:
            raise ConfigError(f"Levels: mult needs num_down + 1 = {self.num_down + 1} entries, got {len(self.mult)}")


@dataclasses.dataclass(frozen=True)
class WithLevels:
    levels: Levels = field(factory=Levels, doc="A nested config whose check relates two fields.")


def test_override_checks_a_nested_config_with_all_of_its_overrides():
    # Neither override is valid alone; together they are, whichever comes first.
    for items in (["levels.num_down=3", "levels.mult=(1,2,2,4)"], ["levels.mult=(1,2,2,4)", "levels.num_down=3"]):
        assert override(WithLevels(), items).levels == Levels(num_down=3, mult=(1, 2, 2, 4))
    with pytest.raises(ConfigError, match="mult needs num_down \\+ 1 = 4 entries, got 3"):
        override(WithLevels(), ["levels.num_down=3"])


@pytest.mark.parametrize(
    "item, needles",
    [
        ("num_envs=abc", ["'num_envs'", "'abc'", "int"]),
        ("num_envs=1.5", ["'num_envs'", "'1.5'", "int"]),
        ("gamma=fast", ["'gamma'", "'fast'", "float"]),
        ("anneal=maybe", ["'anneal'", "'maybe'", "bool"]),
        ("hidden=64,x", ["hidden[1]", "'x'", "int"]),
        ("lr_schedule=1,2,3", ["'lr_schedule'", "'1,2,3'", "tuple[int, float]"]),
        ("mode=evaluate", ["'mode'", "'evaluate'", "'train', 'eval'"]),
        ("env.backend=mjxx", ["env.backend", "mjxx", "'mjx', 'generalized', 'spring'", "did you mean 'mjx'"]),
        ("env.name=hoper", ["env.name", "'hoper'", "'hopper', 'humanoid', 'ant'", "did you mean 'hopper'"]),
        ("opt=rmsprop", ["opt", "'rmsprop'", "'adam', 'sgd'"]),
        ("ppo.clip_eps=1.5", ["ppo.clip_eps=1.5 is out of range [0, 1]"]),
        ("ppo.num_epochs=0", ["ppo.num_epochs=0 is out of range [1, inf]"]),
        ("hidden=64,0", ["hidden[1]=0 is out of range [1, inf]"]),
        ("max_grad_norm=-1", ["max_grad_norm=-1.0 is out of range [0, inf]"]),
        ("gamma=nan", ["gamma=nan is out of range [0, 1]"]),
        ("num_envs=none", ["'num_envs'", "'none'", "int"]),
        ("ppo=3", ["ppo", "nested PPOConfig", "ppo.learning_rate"]),
        ("seed.value=3", ["seed.value", "not a nested config"]),
        ("num_envs", ["dotted.key=value", "'num_envs'"]),
        ("=3", ["malformed key"]),
        ("ppo..clip_eps=0.1", ["malformed key"]),
    ],
)
def test_override_bad_values_name_key_value_and_expectation(item, needles):
    msg = _err(override, TrainConfig(), [item])
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"


def test_override_unknown_keys_suggest_dotted_path():
    msg = _err(override, TrainConfig(), ["num_env=3"])
    assert "'num_env'" in msg and "did you mean 'num_envs'" in msg
    assert "num_envs, seed, total_steps" in msg  # the allowed keys are listed
    msg = _err(override, TrainConfig(), ["ppo.lerning_rate=1e-3"])
    assert "'ppo.lerning_rate'" in msg and "in PPOConfig" in msg and "did you mean 'ppo.learning_rate'" in msg
    # A nested key given at the wrong level is found by its leaf name.
    msg = _err(override, TrainConfig(), ["learning_rate=1e-3"])
    assert "did you mean 'ppo.learning_rate'" in msg
    msg = _err(override, TrainConfig(), ["middle.deep.dept=1"])
    assert "'middle.deep.dept'" in msg and "did you mean 'middle.deep.depth'" in msg
    msg = _err(override, TrainConfig(), ["zzzzqqq=1"])
    assert "'zzzzqqq'" in msg and "did you mean" not in msg


def test_override_rejects_plain_string():
    msg = _err(override, TrainConfig(), "num_envs=3")
    assert "sequence" in msg


# -- validate -----------------------------------------------------------------------------------


def test_post_init_validation_at_construction():
    with pytest.raises(ConfigError, match=r"clip_eps=1.5 is out of range \[0, 1\]"):
        PPOConfig(clip_eps=1.5)
    with pytest.raises(ConfigError, match=r"mode='test' is not one of 'train', 'eval'"):
        TrainConfig(mode="test")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"env.name='walker' is not one of"):
        TrainConfig(env=EnvConfig(name="walker"))
    with pytest.raises(ConfigError, match=r"num_envs=0 is out of range \[1, inf\]"):
        TrainConfig(num_envs=0)
    # Edges of inclusive bounds are allowed.
    assert PPOConfig(clip_eps=0.0).clip_eps == 0.0 and PPOConfig(clip_eps=1.0).clip_eps == 1.0


def test_validate_without_post_init():
    good = Unchecked()
    assert validate(good) is good
    with pytest.raises(ConfigError, match=r"widths=\[1, 2\] has type list, expected tuple\[int, \.\.\.\]"):
        validate(Unchecked(widths=[1, 2]))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"widths\[0\]=0 is out of range \[1, inf\]"):
        validate(Unchecked(widths=(0, 3)))
    with pytest.raises(ConfigError, match=r"widths\[1\]='a' has type str, expected int"):
        validate(Unchecked(widths=(1, "a")))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"rate=2 is out of range \[0, 1\]"):
        validate(Unchecked(rate=2))
    with pytest.raises(ConfigError, match=r"rate=None but the field has type float"):
        validate(Unchecked(rate=None))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="expected a config dataclass instance"):
        validate({"rate": 0.1})


# -- describe / docs ------------------------------------------------------------------------------


def _logical_rows(text: str) -> list[str]:
    """Table rows of describe() with the wrapped doc continuation lines joined back on."""
    rows: list[str] = []
    for line in text.splitlines():
        if line.startswith(" ") and rows:
            rows[-1] += " " + line.strip()
        else:
            rows.append(line)
    return rows


def test_describe_lists_every_leaf_with_type_value_and_doc():
    text = describe(TrainConfig)
    lines = _logical_rows(text)
    assert "default" in lines[1] and "meaning" in lines[1]
    leaves = _flatten(to_dict(TrainConfig()))
    for key in leaves:
        assert any(line.split()[0] == key for line in lines[3:] if line.strip()), key
    row = next(line for line in lines if line.startswith("ppo.clip_eps "))
    assert "float" in row and "0.2" in row and "PPO ratio clip epsilon" in row and "[0, 1]" in row
    row = next(line for line in lines if line.startswith("env.name "))
    assert "'hopper'" in row and "hopper, humanoid, ant" in row
    row = next(line for line in lines if line.startswith("hidden "))
    assert "tuple[int, ...]" in row and "(64, 64)" in row
    row = next(line for line in lines if line.startswith("opt "))
    assert "str | None" in row
    row = next(line for line in lines if line.startswith("env.backend "))
    assert "{mjx|generalized|spring}" in row

    cur = describe(override(TrainConfig(), ["ppo.clip_eps=0.3", "extra.width=9"]))
    cur_lines = _logical_rows(cur)
    assert "value" in cur_lines[1]
    assert "0.3" in next(line for line in cur_lines if line.startswith("ppo.clip_eps "))
    assert "9" in next(line for line in cur_lines if line.startswith("extra.width "))
    assert "<required>" in describe(Required)


def test_fields_without_doc():
    assert fields_without_doc(TrainConfig) == []
    assert fields_without_doc(PPOConfig()) == []
    assert fields_without_doc(Undocumented) == ["b", "c", "inner"]  # Deep's own field is documented
    assert fields_without_doc(Outer) == ["inner.x", "maybe.x"]


@pytest.mark.parametrize("command", [["ppo", "train"], ["reward", "train"], ["dart", "train"], ["stride", "train"],
                                     ["stride", "adapt"]])
def test_help_config_fits_100_columns(command, capsys):
    """Issue #33.7: every line of every train verb's ``--help-config`` is at most 100 characters, and each key's
    meaning is still there, whole (wrapped below its key). ~1 s each."""
    from jaxprior.cli import main

    assert main(command + ["--help-config"]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= 100, max(lines, key=len)
    assert len(lines) > 20 and any(line.strip() == "meaning" for line in lines)
    joined = " ".join(line.strip() for line in lines)
    assert "PRNG seed" in joined or "seed" in joined


# --------------------------------------------------------------------------------------------------
# Resuming: compatible(saved, requested)
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Trainer:
    lr: float = field(3e-4, doc="step size")
    sizes: tuple[int, ...] = field((64, 64), doc="widths")
    total_steps: int = field(1000, doc="the run's length")
    log_every: int = field(10, doc="log cadence", inert=True)


@dataclasses.dataclass(frozen=True)
class Experiment:
    seed: int = field(0, doc="seed")
    trainer: Trainer = field(factory=Trainer, doc="the trainer")
    RESUME_BUDGET: typing.ClassVar[dict] = {"trainer.total_steps": "steps_done"}


def test_resume_rules_are_read_from_the_classes():
    assert resume_rules(Experiment()) == (frozenset({"trainer.log_every"}), {"trainer.total_steps": "steps_done"})
    assert resume_rules(Experiment) == resume_rules(Experiment())
    # a mapping of configs (a chapter's sub-run): each value's rules under its key; plain values have none
    assert resume_rules({"setting": "task", "exp": Experiment()}) == (
        frozenset({"exp.trainer.log_every"}), {"exp.trainer.total_steps": "steps_done"})
    assert resume_rules(Trainer()) == (frozenset({"log_every"}), {})  # a budget is the whole run's, not the trainer's


def test_compatible_names_each_differing_key_outside_the_budget_and_inert_keys():
    saved = json.loads(json.dumps(to_dict(Experiment())))
    compatible(saved, Experiment(trainer=Trainer(total_steps=5000, log_every=1)))  # budget and inert keys may change
    compatible(saved, Experiment(trainer=Trainer(sizes=(64, 64))))  # a tuple equals the saved list
    with pytest.raises(ConfigMismatchError) as info:
        compatible(saved, Experiment(seed=3, trainer=Trainer(sizes=(64, 32), total_steps=7)), where="/runs/a/100")
    message = str(info.value)
    assert message.startswith("/runs/a/100 differs in 2 key(s): ")
    assert "seed: saved 0, requested 3" in message and "trainer.sizes: saved [64, 64], requested [64, 32]" in message
    assert "total_steps" not in message and len(info.value.lines) == 2
    # the budget is a key of Experiment, not of Trainer alone: there it must match
    assert differences(to_dict(Trainer()), Trainer(total_steps=7)) == ["total_steps: saved 1000, requested 7"]
    # keys on one side only; 3 == 3.0 is the same value, True == 1 is not
    assert differences({"seed": 0.0, "trainer": to_dict(Trainer()), "old": 1}, Experiment()) == [
        "old: saved 1, requested <absent>"]
    assert differences({"flag": 1}, {"flag": True}) == ["flag: saved 1, requested True"]


def test_compatible_caps_the_listed_keys():
    saved = {f"k{i:02d}": i for i in range(14)}
    with pytest.raises(ConfigMismatchError) as info:
        compatible(saved, {})
    assert "differs in 14 key(s)" in str(info.value) and str(info.value).endswith("; ... and 4 more")
