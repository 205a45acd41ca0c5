"""The replay viewer in a real browser: headless Chromium opens the demo's replay.html, the
slider moves the drawn time, no console errors; screenshots are kept for a person to look at."""

import os
import shutil
import time

import numpy as np
import pytest

from m3p.sim import EpisodeOptions, run_episode
from m3p.viz.plots import write_run_figures


def _browser():
    missing = [b for b in ("chromium", "chromedriver") if shutil.which(b) is None]
    try:
        from selenium import webdriver
    except ImportError:
        missing.append("selenium")
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must install {missing} (.ci/run does)")
        pytest.skip(f"no {missing} here")
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    o = Options()
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1300,1100"):
        o.add_argument(a)
    o.binary_location = shutil.which("chromium")
    o.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=o)


def test_the_demo_replay_plays_in_headless_chromium(maze, tmp_path):
    from selenium.webdriver.common.by import By

    out = tmp_path / "demo"
    ep = run_episode(maze, seed=0, options=EpisodeOptions(true_pose=(3.4, 0.6, -1.57), out_dir=out))
    assert write_run_figures(out, animation=False) == []
    page = out / "replay.html"
    assert 10_000 < page.stat().st_size < 5_000_000  # self-contained and small
    text = page.read_text()
    assert "http://" not in text and "https://" not in text  # nothing fetched from a network
    driver = _browser()
    try:
        driver.get(page.as_uri())
        time.sleep(0.5)
        start = driver.find_element(By.ID, "time").text
        driver.save_screenshot(str(tmp_path / "replay_start.png"))
        driver.execute_script("const s = document.getElementById('slider'); s.value = s.max;"
                              "s.dispatchEvent(new Event('input'));")
        time.sleep(0.3)
        end = driver.find_element(By.ID, "time").text
        driver.save_screenshot(str(tmp_path / "replay_end.png"))
        if os.environ.get("M3P_KEEP_SCREENSHOTS"):
            shutil.copy(tmp_path / "replay_end.png", os.environ["M3P_KEEP_SCREENSHOTS"])
        driver.find_element(By.ID, "play").click()  # plays from the start again
        time.sleep(0.6)
        playing = driver.find_element(By.ID, "time").text
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
    assert start.startswith("t = 0.1 s") and end.startswith(f"t = {ep.summary['sim_time_s']:.1f} s"), (start, end)
    assert playing != end and not playing.startswith("t = 0.1 s "), playing
    assert errors == []
    from m3p.viz.replay import replay_data

    tested = replay_data(out)["certificates"]  # the look-alikes drawn from the localization on
    assert ep.summary["certified"] and len(tested) == 1
    assert len(tested[0]["tested"]) == ep.summary["lookalikes_tested"] >= 1


def test_a_lidar_episodes_replay_draws_the_laser_returns(tmp_path):
    import matplotlib.image as mpimg
    from selenium.webdriver.common.by import By

    from m3p.world.generate import rooms_world, with_lidar
    from m3p.world.loader import world_from_dict

    world = world_from_dict(with_lidar(rooms_world(2, 2, seed=0)), source="rooms-2x2-lidar")
    out = tmp_path / "run"
    run_episode(world, seed=1, options=EpisodeOptions(out_dir=out))
    assert write_run_figures(out, animation=False) == []
    driver = _browser()
    try:
        driver.get((out / "replay.html").as_uri())
        time.sleep(0.5)
        driver.save_screenshot(str(tmp_path / "lidar_replay.png"))
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        key = driver.find_element(By.ID, "scankey").is_displayed()
    finally:
        driver.quit()
    if os.environ.get("M3P_KEEP_SCREENSHOTS"):
        shutil.copy(tmp_path / "lidar_replay.png", os.environ["M3P_KEEP_SCREENSHOTS"])
    assert errors == [] and key
    img = mpimg.imread(tmp_path / "lidar_replay.png")[..., :3]
    pink = (np.abs(img - np.array([0xE3, 0x77, 0xC2]) / 255.0).max(axis=-1) < 0.02).sum()
    assert pink > 200  # the returns' dots (3 x 3 pixels each) and the key's swatch
