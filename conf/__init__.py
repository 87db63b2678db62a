"""torchparam's Hydra configs, shipped in the wheel as the package ``torchparam.conf``."""
