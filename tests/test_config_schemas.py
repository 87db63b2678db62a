"""Every config schema stays in step with the constructor it builds and with its YAML file.

The tests of one schema against its class are here, once for all schemas; a test module of a class
keeps only what is particular to it (the Kalman explorer's gamma following the agent's, ...).
"""

import dataclasses
import importlib
import inspect
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import torchparam.run  # noqa: F401  (registers schemas and resolvers)
from torchparam.config import SCHEMAS, VARIANTS, build

CONF = Path(__file__).resolve().parents[1] / "conf"
#: arguments the loop hands over at run time, per group (not config keys)
RUNTIME = {"env": {"runs", "device"}, "agent": {"runs", "obs_dim", "space", "generator"},
           "explorer": {"runs", "num_actions", "num_params"}}


def target_of(schema):
    module, _, name = schema._target_.rpartition(".")
    return getattr(importlib.import_module(module), name)


def compose_group(group, name):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=[f"{group}={name}"])


def test_every_shipped_group_file_has_a_schema_and_every_schema_a_file():
    for group in RUNTIME:
        files = {p.stem for p in (CONF / group).glob("*.yaml")}
        assert files == {n for g, n, _ in SCHEMAS if g == group} | {n for g, n, _ in VARIANTS if g == group}, group


@pytest.mark.parametrize("group, name, option", VARIANTS, ids=[f"{g}/{n}" for g, n, _ in VARIANTS])
def test_a_variant_composes_against_its_options_schema_and_builds(group, name, option):
    schema = next(s for g, n, s in SCHEMAS if (g, n) == (group, option))
    cfg = compose_group(group, name)
    assert cfg[group]._target_ == schema._target_
    assert set(cfg[group].keys()) == {f.name for f in dataclasses.fields(schema)}
    assert cfg[group] != compose_group(group, option)[group], "a variant changes some value"
    if group == "explorer":
        assert type(build(cfg.explorer, runs=2, num_actions=3, num_params=1)) is target_of(schema)


@pytest.mark.parametrize("group, name, schema", SCHEMAS, ids=[f"{g}/{n}" for g, n, _ in SCHEMAS])
def test_schema_fields_equal_constructor_keywords_and_defaults(group, name, schema):
    target = target_of(schema)
    params = inspect.signature(target).parameters
    accepted = {k: p for k, p in params.items() if k not in RUNTIME[group] and p.kind is not p.VAR_KEYWORD}
    forwarded = getattr(target, "FORWARDS_TO", None)  # **kwargs handed on to another class (agent=pdqn)
    if forwarded is not None:
        skip = {*RUNTIME[group], *target.NOT_FORWARDED}
        accepted = {**{k: p for k, p in inspect.signature(forwarded).parameters.items()
                       if k not in skip and p.kind is not p.VAR_KEYWORD}, **accepted}
    fields = {f.name: f for f in dataclasses.fields(schema) if f.name != "_target_"}
    assert set(fields) == set(accepted), f"{group}/{name}: schema {sorted(fields)} vs constructor {sorted(accepted)}"
    for key, f in fields.items():
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        if OmegaConf.is_config(default) or isinstance(default, str) and default.startswith("${"):
            continue  # interpolations such as ${agent.gamma} resolve at composition
        want = accepted[key].default
        if want is inspect.Parameter.empty:
            continue
        if isinstance(want, tuple):
            want = list(want)
        empty = want is None and default in ({}, [])  # None in Python, an empty container in YAML
        assert default == want or empty, f"{group}/{name}.{key}: {default!r} != {want!r}"


@pytest.mark.parametrize("group, name, schema", SCHEMAS, ids=[f"{g}/{n}" for g, n, _ in SCHEMAS])
def test_yaml_file_composes_against_its_schema(group, name, schema):
    cfg = compose_group(group, name)
    assert cfg[group]._target_ == schema._target_
    assert set(cfg[group].keys()) == {f.name for f in dataclasses.fields(schema)}


@pytest.mark.parametrize("group, name, schema", SCHEMAS, ids=[f"{g}/{n}" for g, n, _ in SCHEMAS])
def test_a_composed_group_holds_its_schemas_defaults(group, name, schema):
    """The YAML files add no values of their own: their interpolations give the schema's default."""
    composed = OmegaConf.to_container(compose_group(group, name)[group], resolve=True)
    for f in dataclasses.fields(schema):
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            continue  # no default: the composed file must give it
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if OmegaConf.is_config(default) or isinstance(default, str) and default.startswith("${"):
            continue  # the schema's own interpolations (the Kalman explorer's gamma is the agent's)
        assert composed[f.name] == default, f"{group}/{name}.{f.name}"


@pytest.mark.parametrize("name, schema", [(n, s) for g, n, s in SCHEMAS if g == "explorer"],
                         ids=[n for g, n, _ in SCHEMAS if g == "explorer"])
def test_a_composed_explorer_builds_its_class(name, schema):
    explorer = build(compose_group("explorer", name).explorer, runs=2, num_actions=6, num_params=1)
    assert type(explorer) is target_of(schema)


def test_the_goal_preset_explores_with_meta_episode():
    """docs/BENCHMARKS.md's ten full-budget runs of 0.786 ran `experiment=bench_goal explorer=meta_episode`."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        preset = compose("config", overrides=["experiment=bench_goal"])
        named = compose("config", overrides=["experiment=bench_goal", "explorer=meta_episode"])
        earlier = compose("config", overrides=["experiment=bench_goal", "explorer=epsilon_ou_steps"])
    assert OmegaConf.to_container(preset, resolve=True) == OmegaConf.to_container(named, resolve=True)
    assert preset.explorer.signal == "episode" and preset.explorer.reading == "direct"
    assert OmegaConf.to_container(earlier.explorer) != OmegaConf.to_container(preset.explorer)


def test_meta_episode_is_the_episodic_meta_command_of_the_goal_benchmarks():
    """docs/BENCHMARKS.md's Goal blocks ran the long form; the variant must be the same explorer."""
    long_form = ["explorer=meta", "explorer.signal=episode", "explorer.reading=direct", "explorer.sigma_max=0.5",
                 "explorer.sigma_zero=0.3", "explorer.b0=20", "explorer.slope=20", "explorer.mu=0.5"]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        long_cfg = compose("config", overrides=["experiment=bench_goal", *long_form])
        short_cfg = compose("config", overrides=["experiment=bench_goal", "explorer=meta_episode"])
    assert OmegaConf.to_container(long_cfg.explorer) == OmegaConf.to_container(short_cfg.explorer)
