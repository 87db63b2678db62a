"""The paper's claims and the authors' stored results, each on a reduced but discriminating run.

The full-size numbers and pictures are in docs/REPRODUCTION.md.
"""

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

import torchparam.run  # noqa: F401  (registers schemas and resolvers)
from torchparam.app import run_experiment

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def run_preset(tmp_path, name, *overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=[f"experiment={name}", "figure=false", "checkpoint=false", *overrides])
    summary = run_experiment(cfg, tmp_path / name)
    return summary, dict(np.load(tmp_path / name / "metrics.npz"))


def test_fig1a_both_tuples_learned_yet_engagement_below_7_5(tmp_path):
    _, d = run_preset(tmp_path, "fig1a")
    mean = d["engagement"].mean(0)
    assert mean.max() < 7.5  # the paper: "always remains below 7.5" (sigma 20 caps it near 5.9)
    assert d["prob"][:, 199, 5].mean() > 0.8 and d["prob"][:, -1, 1].mean() > 0.8  # a6, then a2 chosen
    assert abs(np.median(d["theta"][:, 199, 5]) + 20) < 6 and abs(np.median(d["theta"][:, -1, 1]) + 20) < 6


def test_fig1b_near_optimum_before_the_switch_then_lost(tmp_path):
    _, d = run_preset(tmp_path, "fig1b")
    mean = d["engagement"].mean(0)
    assert mean[300:400].mean() >= 7.5  # sigma 10 caps perfect choices near 9.1
    assert mean[-100:].mean() <= 5.0  # (a6, +20) is too far from the learned -20 for sigma 10


def test_fig1c_kalman_keeps_choosing_both_a2_and_a6_without_following_the_switches(tmp_path):
    # the paper: Kalman Q-learning "progressively learns the average of two alternative conditions". 100 runs
    # (a choice share of 10 runs has a standard error of about 0.1, so a 10-run bound was a coin toss), over the
    # balanced steps 800-2399 (two phases of each tuple): a2 and a6 are both kept and the others dropped, and the
    # choice does not follow the phases (meta's P(a2) is 0.73 higher in a2's phases than in a6's; Kalman's within
    # 0.04 on seeds 0-7). The one measured asymmetry: a6 is chosen more, by 0.08-0.19 on those seeds.
    _, d = run_preset(tmp_path, "fig1c", "steps=2400", "runs=100")
    p = d["prob"]  # [R, T, K]
    p2, p6 = p[:, 800:2400, 1].mean(), p[:, 800:2400, 5].mean()
    assert p2 > 0.3 and p6 > 0.3 and p2 + p6 > 0.85 and abs(p2 - p6) < 0.3
    a2_phases, a6_phases = np.r_[800:1200, 1600:2000], np.r_[1200:1600, 2000:2400]
    assert abs(p[:, a2_phases, 1].mean() - p[:, a6_phases, 1].mean()) < 0.15
    cov = d["ktd_cov_diag"].mean(0)
    assert cov[-1, [1, 5]].max() < 0.1 * cov[0, [1, 5]].min()  # the uncertainty of both has fallen
    first = d["engagement"].mean(0)[:400]
    assert first.max() > 6.0  # the first tuple is found quickly


@pytest.mark.slow
def test_fig1d_meta_reconverges_near_10_after_each_switch(tmp_path):
    _, d = run_preset(tmp_path, "fig1d")
    e, sigma, beta = d["engagement"], d["sigma"].mean(0), d["beta"].mean(0)
    last = e[:, -200:].mean(1)
    assert np.median(last) >= 9.5 and (last >= 9).sum() >= 8  # the odd run stays stuck at E = 0
    for s in (1000, 2000, 3000):
        before = sigma[s - 50:s].mean()
        assert sigma[s:s + 200].max() >= 1.5 * before and sigma[s + 800:s + 1000].mean() < 0.5 * sigma[s:s + 200].max()
        assert beta[s:s + 200].min() < beta[s - 50:s].mean()


@pytest.mark.slow
def test_fig2_meta_above_kalman_and_fixed_and_fixed_plateaus_below_the_sigma_19_ceiling(tmp_path):
    means, plateaus = {}, {}
    for explorer in ("fixed", "meta", "kalman"):
        s, d = run_preset(tmp_path / explorer, "fig2", f"explorer={explorer}")
        means[explorer] = s["mean_engagement"]
        plateaus[explorer] = np.mean([d["engagement"].mean(0)[p - 200:p].mean() for p in (2000, 3000, 4000)])
    assert means["meta"] > means["kalman"] + 1.0 and means["meta"] > means["fixed"] + 1.0
    assert 4.0 < plateaus["fixed"] < 6.2 + 0.1  # "never exceeds a plateau of about 6"
    assert plateaus["meta"] > 9.0


# The authors' table (100 runs each; docs/REPRODUCTION.md: all within 0.3 at 100 runs); 30 runs here, so the
# tolerance widens by two standard errors of a 30-run mean.
TABLE = {"tcds_fixed": (5.12, 0.46), "tcds_kalman": (4.04, 0.73), "tcds_meta": (8.40, 0.76),
         "tcds_meta_fast": (7.84, 1.46), "tcds_meta2016": (8.35, 0.48)}


@pytest.mark.slow
@pytest.mark.parametrize("preset", sorted(TABLE))
def test_authors_table_within_tolerance(tmp_path, preset):
    mean, sd = TABLE[preset]
    s, _ = run_preset(tmp_path, preset, "runs=30")
    spread = max(sd, s["sd_engagement_over_runs"])  # two standard errors of a 30-run mean
    assert abs(s["mean_engagement"] - mean) <= 0.3 + 2 * spread / np.sqrt(30)
