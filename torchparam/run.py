"""``python -m torchparam.run``: the Hydra application that runs one configured experiment."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchparam.config import register_configs
from torchparam.loop import run_experiment


def config_path() -> str:
    """Where the configs are: the checkout's top-level ``conf/``, else the copy shipped in the wheel."""
    checkout = Path(__file__).resolve().parent.parent / "conf"
    if (checkout / "config.yaml").is_file():
        return str(checkout)
    if importlib.util.find_spec("torchparam.conf") is not None:
        return "pkg://torchparam.conf"
    raise FileNotFoundError("torchparam: no configs found (neither a checkout's conf/ nor the package torchparam.conf)")


register_configs()


@hydra.main(version_base="1.3", config_path=config_path(), config_name="config")
def main(cfg: DictConfig) -> None:
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    summary = run_experiment(cfg, out_dir)
    key = summary.get("metric", "engagement")
    if f"mean_{key}" in summary:
        print(f"torchparam: mean {key} {summary[f'mean_{key}']:.3f} over {summary['runs']} runs")
    print(f"torchparam: outputs in {out_dir}")


if __name__ == "__main__":
    main()
