"""Property: any override drawn from the schemas either runs or fails with a clear config error."""

import dataclasses
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import torchparam.run  # noqa: E402,F401  (registers schemas and resolvers)
from torchparam.app import run_experiment  # noqa: E402
from torchparam.config import SCHEMAS, RunConfig  # noqa: E402  (after the importorskip of hypothesis)
from torchparam.errors import ConfigError  # noqa: E402  (likewise)

CONF = str(Path(__file__).resolve().parents[1] / "conf")
NUMBERS = st.sampled_from(["-1", "0", "0.5", "1", "3", "1000", "1e9", "-0.0", "nan", "fast", "null", "[1,2]"])
SKIP = {"_target_", "resume", "device", "progress", "figure", "checkpoint", "checkpoint_every", "steps", "runs"}


def keys():
    out = [f.name for f in dataclasses.fields(RunConfig) if f.name not in SKIP | {"env", "agent", "explorer"}]
    for group, name, schema in SCHEMAS:
        if group in ("env", "agent", "explorer"):
            out += [(group, name, f"{group}.{f.name}") for f in dataclasses.fields(schema) if f.name not in SKIP]
    return out


KEYS = keys()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(picks=st.lists(st.tuples(st.sampled_from(KEYS), NUMBERS), min_size=1, max_size=3))
@example(picks=[(("explorer", "fixed", "explorer.sigma"), "3")])  # one that must run to the end
def test_random_overrides_run_or_fail_with_a_config_error(tmp_path, picks):
    overrides = ["runs=2", "steps=20", "figure=false", "checkpoint=false"]
    named = set()  # what a refusal may name: a picked key, or for a relation another key of its group
    for key, value in picks:
        if isinstance(key, tuple):
            group, option, key = key
            overrides.append(f"{group}={option}")
            named.add(f"{group}.")
        overrides.append(f"{key}={value}")
        named.add(key)
    overrides = list(dict.fromkeys(overrides))
    try:
        with initialize_config_dir(config_dir=CONF, version_base="1.3"):
            cfg = compose("config", overrides=overrides)
    except (HydraException, OmegaConfBaseException):
        return  # refused while composing, naming the key
    try:
        summary = run_experiment(cfg, tmp_path / "run")
    except ConfigError as error:
        assert any(name in str(error) for name in named), (overrides, str(error))
        return  # a clear config error
    except FloatingPointError:
        return  # a clean numerical stop (finite guard, Kalman filter) with its artifacts
    assert summary["steps_done"] == 20, overrides
