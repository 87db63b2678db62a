"""Every config schema stays in step with the constructor it builds and with its YAML file."""

import dataclasses
import importlib
import inspect
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import torchparam.run  # noqa: F401  (registers schemas and resolvers)
from torchparam.config import SCHEMAS

CONF = Path(__file__).resolve().parents[1] / "conf"
#: arguments the loop hands over at run time, per group (not config keys)
RUNTIME = {"env": {"runs", "device"}, "agent": {"runs", "obs_dim", "space", "generator"},
           "explorer": {"runs", "num_actions", "num_params"}}


def target_of(schema):
    module, _, name = schema._target_.rpartition(".")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("group, name, schema", SCHEMAS, ids=[f"{g}/{n}" for g, n, _ in SCHEMAS])
def test_schema_fields_equal_constructor_keywords_and_defaults(group, name, schema):
    target = target_of(schema)
    params = inspect.signature(target).parameters
    accepted = {k: p for k, p in params.items() if k not in RUNTIME[group] and p.kind is not p.VAR_KEYWORD}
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
    if not (CONF / group / f"{name}.yaml").is_file():
        pytest.skip(f"conf/{group}/{name}.yaml not shipped")
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[f"{group}={name}"])
    assert cfg[group]._target_ == schema._target_
    assert set(cfg[group].keys()) == {f.name for f in dataclasses.fields(schema)}
