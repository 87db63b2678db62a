"""A real TensorBoard server on a real run's ``tb/``: what a browser would be served (loopback only)."""

import json
import shutil
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TENSORBOARD = Path(sys.executable).parent / "tensorboard"
HOST = "127.0.0.1"
STARTUP_S = 60


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def get(base: str, path: str, **query):
    url = f"{base}{path}" + ("?" + urllib.parse.urlencode(query) if query else "")
    with urllib.request.urlopen(url, timeout=10) as response:
        return json.loads(response.read())


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    res = subprocess.run([sys.executable, "-m", "torchparam.run", "runs=2", "steps=300", "figure=false",
                          f"hydra.run.dir={out}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def server(run_dir, tmp_path_factory):
    """The base URL of a TensorBoard serving ``run_dir/tb``, once its scalars are loaded; killed afterwards."""
    if not TENSORBOARD.is_file():
        pytest.skip(f"no tensorboard console script at {TENSORBOARD}")
    port = free_port()
    log = tmp_path_factory.mktemp("tb_server") / "server.log"
    with open(log, "w") as sink:
        proc = subprocess.Popen([str(TENSORBOARD), "--logdir", str(run_dir / "tb"), "--port", str(port),
                                 "--host", HOST, "--load_fast=false"], stdout=sink, stderr=subprocess.STDOUT)
    base = f"http://{HOST}:{port}"
    try:
        deadline = time.monotonic() + STARTUP_S
        while True:
            if proc.poll() is not None:
                pytest.fail(f"tensorboard exited with {proc.returncode}:\n{log.read_text()}")
            try:  # loaded in the background, file by file: wait for the last step and the end-of-run summary
                tags = get(base, "/data/plugin/scalars/tags").get(".", {})
                if "summary/mean_engagement" in tags and "env/engagement" in tags and \
                        len(get(base, "/data/plugin/scalars/scalars", run=".", tag="env/engagement")) == 300:
                    break
            except OSError:  # not listening yet (URLError and connection resets are OSErrors)
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"tensorboard served not all of the run within {STARTUP_S} s:\n{log.read_text()}")
            time.sleep(0.5)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_server_lists_the_runs_scalar_tags(server):
    tags = get(server, "/data/plugin/scalars/tags")
    assert list(tags) == ["."]  # the tb/ folder itself is the one run
    assert {"env/engagement", "env/reward", "explore/beta", "explore/sigma", "agent/theta/a1", "agent/prob/a6",
            "summary/mean_engagement"} <= set(tags["."])


def test_server_serves_the_per_step_means_of_metrics_npz(server, run_dir):
    d = np.load(run_dir / "metrics.npz")
    for tag, name, column in (("env/engagement", "engagement", None), ("agent/theta/a2", "theta", 1)):
        rows = get(server, "/data/plugin/scalars/scalars", run=".", tag=tag)  # [[wall_time, step, value], ...]
        steps = [int(step) for _, step, _ in rows]
        values = np.array([value for _, _, value in rows])
        assert steps == list(range(300)), tag
        mean = d[name].mean(0) if column is None else d[name][:, :, column].mean(0)
        np.testing.assert_allclose(values, mean, atol=1e-5, err_msg=tag)


def test_server_serves_the_figure_1_layout(server):
    layout = get(server, "/data/plugin/custom_scalars/layout")
    (category,) = layout["category"]
    assert category["title"] == "Figure 1"
    charts = {chart["title"]: chart["multiline"]["tag"] for chart in category["chart"]}
    assert charts["engagement"] == ["env/engagement", "env/reward"]
    assert charts["learned parameters theta"] == [f"agent/theta/a{k}" for k in range(1, 7)]
    assert charts["exploration"] == ["explore/beta", "explore/sigma"]


@pytest.mark.slow
def test_headless_chromium_screenshot_of_the_scalars_dashboard(server):
    """Renders the page as a browser does and saves ``docs/img/tensorboard.png`` (needs Debian's ``chromium``)."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install chromium)")
    shot = ROOT / "docs" / "img" / "tensorboard.png"
    shot.parent.mkdir(parents=True, exist_ok=True)
    page = f"{server}/#scalars&tagFilter=env%2F%7Cexplore%2F&_smoothingWeight=0"  # the env/ and explore/ charts
    res = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                          f"--screenshot={shot}", "--window-size=1400,900", "--virtual-time-budget=15000",
                          page], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert shot.stat().st_size > 20_000  # a rendered page, not a blank one
