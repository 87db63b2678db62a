"""Every ``python -m torchparam.run`` command the README, docs, configs and examples show still composes and builds.

A renamed key, a removed option or a tightened check would otherwise leave a reader with a documented
command that fails. Each command is composed as the CLI composes it, its recipe name checked, and its
experiment built (with at most 2 runs: no check depends on the count) without taking a step.
"""

from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import open_dict

import torchparam.run as cli
from torchparam.app import build_experiment, make_evaluation

ROOT = Path(__file__).resolve().parents[1]
COMMAND = "python -m torchparam.run"
DOCUMENTS = [path for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
                               *sorted((ROOT / "conf").rglob("*.yaml")), *sorted((ROOT / "examples").rglob("*.py")),
                               *sorted((ROOT / "examples").rglob("*.yaml"))]
             if COMMAND in path.read_text()]
#: placeholders the docs write for a value the reader picks
PLACEHOLDERS = {"S": "0", "N": "1"}
#: flags of the CLI that are not overrides
FLAGS = {"-m", "--multirun", "--cfg", "job"}


def commands_in(text: str, comments: bool = False) -> list[str]:
    """The commands of a document: lines of its code blocks (continuations joined, ``VAR="..."`` expanded),
    its inline code spans, its lines that begin with the command (a docstring's), and with ``comments`` (a
    YAML or Python file) the rest of any ``#`` comment line from the command on."""
    found: list[str] = []
    blocks: list[list[str]] = []
    inside = False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            if not inside:
                blocks.append([])
            inside = not inside
        elif inside:
            blocks[-1].append(line)
    for block in blocks:
        variables: dict[str, str] = {}
        for line in "\n".join(block).replace("\\\n", " ").splitlines():
            line = re.split(r"\s#", line)[0].strip()
            assignment = re.fullmatch(r'([A-Z_]+)="([^"]*)"', line)
            if assignment:
                variables[assignment.group(1)] = assignment.group(2)
            elif COMMAND in line:
                for name, value in variables.items():
                    line = line.replace("$" + name, value)
                found.append(" ".join(line[line.index(COMMAND):].split()))
    found += [" ".join(span.split()) for span in re.findall(r"`(python -m torchparam\.run[^`]*)`", text)]
    outside = re.sub(r"```.*?```", "", text, flags=re.S)
    outside = re.sub(r"[ \t]*\\+\n\s*", " ", outside)  # a docstring's command continued on the next line
    lead = r"^(?:\s*#.*?|\s*)" if comments else r"^[\s#]*"
    for line in re.findall(lead + r"(python -m torchparam\.run.*)$", outside, flags=re.M):
        found.append(" ".join(re.split(r"\s#|`", line)[0].split()))
    return found


def overrides_of(command: str) -> list[str] | None:
    """The overrides a command hands Hydra, each sweep at its first value; None for a command that needs a
    run of the reader's (``resume=DIR``) or shows only the syntax (``...``, ``[KEY=VALUE ...]``)."""
    words = [word for word in shlex.split(command[len(COMMAND):]) if word not in FLAGS]
    if any(word.startswith("resume=") or "..." in word or word.startswith("[") for word in words):
        return None
    words = [re.sub(r"=([A-Z])$", lambda m: "=" + PLACEHOLDERS.get(m.group(1), m.group(1)), word) for word in words]
    overrides = []
    for override in OverridesParser.create().parse_overrides(words):
        if override.is_sweep_override():
            overrides.append(f"{override.get_key_element()}={next(override.sweep_string_iterator())}")
        else:
            overrides.append(override.input_line)
    return overrides


def problem_with(overrides: list[str], build: bool = True) -> str | None:
    """What stops these overrides before the first step (None: nothing); Hydra must be initialised.
    ``build=False``: only what stops ``--cfg job``, which prints the composed config and runs nothing."""
    try:
        cfg = compose(config_name="config", overrides=overrides, return_hydra_config=True)
        if not build:
            return None
        cli.check_experiment(cfg.hydra.runtime.choices.get("experiment"))
        with open_dict(cfg):
            del cfg["hydra"]
            cfg.runs = min(int(cfg.runs), 2)
        exp = build_experiment(cfg)
        try:
            make_evaluation(cfg, exp, None)
        finally:
            exp.recorder.close()
    except Exception as error:  # noqa: BLE001  (every refusal is what the test reports)
        return f"{type(error).__name__}: {str(error).splitlines()[0]}"
    return None


def runnable_here(overrides: list[str]) -> bool:
    """Whether this machine has what the command asks for beyond the package (a GPU, the Ray launcher)."""
    if any(o == "device=cuda" for o in overrides) and not torch.cuda.is_available():
        return False
    ray = importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None
    return ray or not any(o == "hydra/launcher=ray" for o in overrides)


@pytest.fixture
def hydra_at_conf(monkeypatch):
    monkeypatch.chdir(ROOT)  # docs/EXTENDING.md's search path is relative to the checkout
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=cli.config_path(), version_base="1.3"):
        yield


#: the benchmark log's commands (about 70) take half a minute: with the reproduction tests (pytest -m slow)
SLOW = {"BENCHMARKS.md"}


@pytest.mark.parametrize("document", [pytest.param(p, marks=pytest.mark.slow) if p.name in SLOW else p
                                      for p in DOCUMENTS], ids=[str(p.relative_to(ROOT)) for p in DOCUMENTS])
def test_every_documented_command_composes_and_builds(document, hydra_at_conf):
    failures, checked, elsewhere, left_out = [], set(), [], []
    for command in commands_in(document.read_text(), comments=document.suffix in (".yaml", ".py")):
        overrides = overrides_of(command)
        if overrides is None:
            left_out.append(command)
            continue
        build = "--cfg" not in command.split()
        if (*overrides, build) in checked:
            continue
        if not runnable_here(overrides):
            elsewhere.append(command)
            continue
        checked.add((*overrides, build))
        problem = problem_with(overrides, build=build)
        if problem is not None:
            failures.append(f"{command}\n    -> {problem}")
    assert not failures, f"{document.relative_to(ROOT)}:\n" + "\n".join(failures)
    if not checked and (elsewhere or left_out):
        pytest.skip(f"needs a GPU or the Ray launcher: {elsewhere}" if elsewhere
                    else f"only a run's own folder or the syntax: {left_out}")
    assert checked, "the document names the command, but none of its mentions was read as one"


def test_the_main_documents_show_commands():
    """An extractor that found nothing would pass every document."""
    names = ("README.md", "docs/BENCHMARKS.md", "docs/REPRODUCTION.md", "docs/SWEEPS.md",
             "conf/experiment/bench_goal.yaml")
    count = {name: len(commands_in((ROOT / name).read_text())) for name in names}
    assert count["README.md"] >= 5 and count["docs/BENCHMARKS.md"] >= 50, count
    assert min(count.values()) >= 2, count


def test_commands_are_found_in_blocks_spans_and_comments():
    text = "\n".join([
        "Run `python -m torchparam.run experiment=bench_goal",
        "runs=3` now.",
        "```bash",
        'C="experiment=bench_goal seed=1"',
        "python -m torchparam.run $C explorer=meta \\",
        "    explorer.mu=0.2    # a comment",
        "```",
        "# python -m torchparam.run env=gym --cfg job",
    ])
    assert commands_in(text) == [
        "python -m torchparam.run experiment=bench_goal seed=1 explorer=meta explorer.mu=0.2",
        "python -m torchparam.run experiment=bench_goal runs=3",
        "python -m torchparam.run env=gym --cfg job",
    ]


def test_overrides_take_a_sweeps_first_value_and_fill_placeholders():
    sweep = "python -m torchparam.run -m explorer=fixed,meta seed=S runs=N '+sweep.agent.gamma=[0.5,0.9]'"
    assert overrides_of(sweep) == ["explorer=fixed", "seed=0", "runs=1", "+sweep.agent.gamma=[0.5,0.9]"]
    assert overrides_of("python -m torchparam.run resume=DIR steps=300000") is None
    assert overrides_of("python -m torchparam.run -m ...") is None


def test_a_stale_command_is_reported(hydra_at_conf):
    assert problem_with(["experiment=bench_goal"]) is None
    assert "replay" in problem_with(["agent=pdqn", "agent.replay.capacity=5"])
    assert "bench_gaol" in problem_with(["experiment=bench_gaol"])
    assert "sigma" in problem_with(["explorer=meta", "explorer.sigma_zero=30"])
