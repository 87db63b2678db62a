"""The validation layer: Number, Choice, register_hparams, check_buffer, and the HPARAMS every module declares."""

import math
import re
import subprocess
import sys

import pytest
import torch
from torch import nn

from torchparam.agent import ParamActorCritic
from torchparam.checks import (
    Choice,
    Number,
    check_buffer,
    check_fits_memory,
    choice,
    hparams_of,
    integer,
    number,
    optional,
    register_hparams,
)
from torchparam.errors import ConfigError
from torchparam.explore import (
    EpsilonExplorer,
    EpsilonOUExplorer,
    ExplorationModule,
    FixedExplorer,
    KalmanExplorer,
    MetaExplorer,
    MetaStateExplorer,
)
from torchparam.spaces import ParamActionSpace

R, K = 7, 3  # R differs from K and from the state counts, so [R] buffers are told apart from the others


# ---- Number ------------------------------------------------------------------------------------
@pytest.mark.parametrize("check, inside, outside, expected", [
    (Number(ge=0), [0, 0.0, 5, 1e300], [-1e-300, -1], "a finite number >= 0"),
    (Number(gt=0), [1e-300, 2], [0, -0.0, -3], "a finite number > 0"),
    (Number(le=1), [1, -1e300], [1.0000001], "a finite number <= 1"),
    (Number(lt=1), [0.999], [1, 2], "a finite number < 1"),
    (Number(ge=0, le=1), [0, 0.5, 1], [-0.1, 1.1], "a finite number in [0, 1]"),
    (Number(gt=0, lt=1), [0.5], [0, 1], "a finite number in (0, 1)"),
    (Number(), [-1e300, 0, 1e300], [], "a finite number"),
    (Number(integer=True, ge=1), [1, 2, 3.0], [0, 2.5, -1], "a positive integer"),
    (Number(integer=True, ge=0), [0, 2], [-1, 0.5], "an integer >= 0"),
    (Number(integer=True, ge=2, le=8), [2, 8], [1, 9], "an integer in [2, 8]"),
    (Number(integer=True, ge=0, lt=2**64), [0, 2**53], [-1, 2**64], "an integer in [0, 18446744073709551616)"),
    (Number(gt=0, finite=False), [1e-9, math.inf], [0, -math.inf], "a number > 0"),
])
def test_number_accepts_within_bounds_and_refuses_outside(check, inside, outside, expected):
    assert check.expected == expected
    for value in inside:
        assert check("group.key", value) == value
    for value in outside:
        with pytest.raises(ConfigError, match=f"^{re.escape(f'group.key must be {expected}, got {value!r}')}$"):
            check("group.key", value)


@pytest.mark.parametrize("value", [True, False, "1", None, [1.0], torch.tensor(1.0), math.nan])
def test_number_refuses_bools_strings_tensors_and_nan(value):
    with pytest.raises(ConfigError, match=f"^{re.escape(f'x must be a finite number, got {value!r}')}$"):
        Number()("x", value)


def test_number_refuses_nan_and_inf_unless_told_and_never_nan():
    for value in (math.inf, -math.inf, math.nan):
        with pytest.raises(ConfigError, match=f"^k must be a finite number, got {value!r}$"):
            number("k", value)
    assert Number(finite=False)("k", -math.inf) == -math.inf
    with pytest.raises(ConfigError, match="k must be a number, got nan"):
        Number(finite=False)("k", math.nan)


def test_integer_returns_an_int_and_refuses_fractions_and_infinities():
    assert integer("k", 3.0, ge=1) == 3 and isinstance(integer("k", 3.0), int)
    assert isinstance(number("k", 3), float)
    for value in (2.5, math.inf, math.nan, True):
        with pytest.raises(ConfigError, match="k must be an integer"):
            integer("k", value)


def test_choice_and_optional_name_the_options():
    assert Choice(("a", "b"))("k", "b") == "b" and choice("k", "a", ["a"]) == "a"
    with pytest.raises(ConfigError, match=r"^agent.rule must be one of \['a', 'b'\], got 'c'$"):
        Choice(("a", "b"))("agent.rule", "c")
    with pytest.raises(ConfigError, match="got 1"):
        Choice(("1",))("k", 1)  # a string choice, not a number
    assert optional(Number(gt=0), "k", None) is None and optional(Number(gt=0), "k", 2) == 2.0
    with pytest.raises(ConfigError, match=r"^explorer.clamp must be null or a number > 0, got -inf$"):
        optional(Number(gt=0, finite=False), "explorer.clamp", -math.inf)


# ---- register_hparams and check_buffer -------------------------------------------------------------
class _Toy(nn.Module):
    HPARAMS = {"rate": Number(ge=0), "hold": Number(integer=True, ge=1)}


def test_register_hparams_checks_and_registers_float_run_buffers():
    toy = _Toy()
    register_hparams(toy, 4, "explorer", rate=0.5, hold=3)
    assert toy.rate.dtype == torch.float32 and toy.rate.tolist() == [0.5] * 4 and toy.hold.tolist() == [3.0] * 4
    assert set(dict(toy.named_buffers())) == {"rate", "hold"} and hparams_of(toy) is _Toy.HPARAMS
    with pytest.raises(ConfigError, match=r"^explorer.rate must be a finite number >= 0, got -1$"):
        register_hparams(_Toy(), 4, "explorer", rate=-1)
    with pytest.raises(ConfigError, match=r"^agent.hold must be a positive integer, got 0.5$"):
        register_hparams(_Toy(), 4, "agent", hold=0.5)
    with pytest.raises(TypeError, match="_Toy.HPARAMS declares no 'speed'"):
        register_hparams(_Toy(), 4, "explorer", speed=1.0)
    assert hparams_of(nn.Linear(1, 1)) == {}


def test_check_buffer_names_the_first_bad_run():
    check_buffer("explorer.tau1", torch.tensor([1.0, 2.0]), Number(gt=0))
    cases = [
        (torch.tensor([1.0, 0.0, -1.0]), Number(gt=0), "a finite number > 0, got 0.0 in run 1"),
        (torch.tensor([1.0, 1.0, math.nan]), Number(), "a finite number, got nan in run 2"),
        (torch.tensor([math.inf]), Number(ge=0), "a finite number >= 0, got inf in run 0"),
        (torch.tensor([1.0, 2.5]), Number(integer=True, ge=1), "a positive integer, got 2.5 in run 1"),
        (torch.tensor([0.5, 1.5]), Number(ge=0, le=1), r"a finite number in \[0, 1\], got 1.5 in run 1"),
        (torch.tensor([0.5, 1.0]), Number(lt=1), "a finite number < 1, got 1.0 in run 1"),
    ]
    for values, check, message in cases:
        with pytest.raises(ConfigError, match=rf"^k must be {message}$"):
            check_buffer("k", values, check)
    check_buffer("k", torch.tensor([math.inf, 1.0]), Number(gt=0, finite=False))
    check_buffer("k", torch.tensor([4.0], dtype=torch.float64), Number(integer=True))


def test_check_fits_memory_refuses_with_the_size_and_the_limit():
    check_fits_memory("explorer.states", 10, 10**6, "tables", limit=10**9)
    with pytest.raises(ConfigError, match=r"^explorer.states=100 needs 2.0 GB for the tables, more than the limit "
                                          r"of 1.0 GB$"):
        check_fits_memory("explorer.states", 100, 2 * 10**9, "the tables", limit=10**9)
    with pytest.raises(ConfigError, match=r"needs [0-9.]+ GB for the tables, more than the [0-9.]+ GB allowed, "
                                          r"half of the [0-9.]+ GB of memory available "
                                          r"\(this machine has [0-9.]+ GB\)$"):
        check_fits_memory("explorer.states", 10**12, 10**30, "the tables")


# ---- the declarations of the modules -----------------------------------------------------------------
def _space():
    return ParamActionSpace.uniform(K, 1, -100, 100)


#: Each class with a builder and its state buffers (float [R] buffers that are not hyper-parameters).
MODULES = {
    FixedExplorer: (lambda: FixedExplorer(R, K, 1), set()),
    MetaExplorer: (lambda: MetaExplorer(R, K, 1), {"r_short", "r_long", "m", "perturbation", "noise_age",
                                                     "episode_return"}),
    MetaStateExplorer: (lambda: MetaStateExplorer(R, K, 1, states=4), set()),
    KalmanExplorer: (lambda: KalmanExplorer(R, K, 1, states=2), set()),
    EpsilonExplorer: (lambda: EpsilonExplorer(R, K, 1), {"epsilon"}),
    EpsilonOUExplorer: (lambda: EpsilonOUExplorer(R, K, 1), set()),
    ParamActorCritic: (lambda: ParamActorCritic(R, 2, _space(), normalize="running"), set()),
}


def _float_run_buffers(module):
    return {n for n, b in module.named_buffers(recurse=False) if b.is_floating_point() and b.shape == (R,)}


@pytest.mark.parametrize("cls", list(MODULES), ids=lambda c: c.__name__)
def test_hparams_are_exactly_the_float_run_buffers_that_are_not_state(cls):
    build, state = MODULES[cls]
    module = build()
    assert isinstance(cls.HPARAMS, dict) and all(isinstance(c, Number) for c in cls.HPARAMS.values())
    assert set(cls.HPARAMS) == _float_run_buffers(module) - state
    assert not set(cls.HPARAMS) & state
    module.check_hparams()  # the defaults pass


def test_every_explorer_class_declares_hparams_and_checks_them():
    explorers = {c for c in MODULES if issubclass(c, ExplorationModule)}
    import torchparam.explore as explore
    assert explorers == {getattr(explore, n) for n in explore.__all__
                         if isinstance(getattr(explore, n), type) and issubclass(getattr(explore, n), ExplorationModule)
                         and getattr(explore, n) is not ExplorationModule}
    # and every explorer class the package defines, exported or not
    import importlib
    import pkgutil
    for info in pkgutil.iter_modules(explore.__path__):
        importlib.import_module(f"torchparam.explore.{info.name}")

    def subclasses(cls):
        return {c for sub in cls.__subclasses__() for c in {sub} | subclasses(sub)}
    defined = {c for c in subclasses(ExplorationModule) if c.__module__.startswith("torchparam.explore")}
    assert explorers == defined
    assert ExplorationModule.HPARAMS == {}
    ExplorationModule().check_hparams()  # the default: nothing declared, nothing to check


@pytest.mark.parametrize("cls", list(MODULES), ids=lambda c: c.__name__)
def test_a_swept_value_is_checked_and_check_hparams_finds_a_bad_run(cls):
    """What a run-axis sweep does: check each value with the declaration, write it, then check_hparams."""
    module = MODULES[cls][0]()
    prefix = "agent" if cls is ParamActorCritic else "explorer"
    for name, check in hparams_of(module).items():
        good = getattr(module, name)[0].item()
        assert check(f"{prefix}.{name}", good) == good
        with pytest.raises(ConfigError, match=f"{prefix}.{name} must be"):
            check(f"{prefix}.{name}", math.nan)
        saved = getattr(module, name).clone()
        getattr(module, name)[3] = math.nan  # a value the sweep should never have written
        with pytest.raises(ConfigError, match=rf"^{prefix}.{name} must be .*, got nan in run 3$"):
            module.check_hparams()
        getattr(module, name).copy_(saved)
    module.check_hparams()


@pytest.mark.parametrize("cls", [MetaExplorer, MetaStateExplorer, KalmanExplorer], ids=lambda c: c.__name__)
def test_check_hparams_checks_sigma_zero_against_sigma_max_run_by_run(cls):
    module = MODULES[cls][0]()
    module.sigma_zero[5] = module.sigma_max[5] + 1.0  # each value passes its own check; the pair does not
    with pytest.raises(ConfigError, match=r"^explorer.sigma_zero must lie in \(0, explorer.sigma_max = 20.0\], "
                                          r"got 21.0 in run 5$"):
        module.check_hparams()


def test_core_modules_import_no_app():
    """The core can be used without Hydra, omegaconf, TensorBoard or matplotlib, and without the app's modules."""
    code = ("import sys\n"
            "import torchparam.agent, torchparam.checks, torchparam.envs, torchparam.errors, torchparam.explore\n"
            "import torchparam.filters.ktd, torchparam.functional, torchparam.nets, torchparam.spaces\n"
            "app = ('hydra', 'omegaconf', 'tensorboard', 'matplotlib')\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in app\n"
            "      or m in ('torchparam.config', 'torchparam.recorder', 'torchparam.app')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
