"""The README's demo picture and caption come from the current `make demo` (`m3p demo`)."""

import json
import re
from pathlib import Path

from PIL import Image

from m3p.cli import DEMO_POSE
from m3p.sim import EpisodeOptions, run_episode

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_demo_picture_and_caption_are_those_of_the_current_demo(maze):
    s = run_episode(maze, seed=0, options=EpisodeOptions(true_pose=DEMO_POSE)).summary
    with Image.open(ROOT / "docs" / "demo_summary.png") as im:
        shown = json.loads(im.info["Description"])
    for k in ("initial_modes", "localized", "correct", "time_to_localize_s", "replans", "collisions", "true_start"):
        assert shown[k] == s[k], f"docs/demo_summary.png is stale ({k}: {shown[k]} vs {s[k]}): run `make demo-picture`"
    caption = " ".join(re.search(r"\*`m3p demo`:(.*?)\*\n", (ROOT / "README.md").read_text(), re.S).group(1).split())
    assert f"keeps {s['initial_modes']} modes" in caption, caption
    assert f"localized correctly at {s['time_to_localize_s']:.1f} s" in caption, caption
    assert f"{s['replans']} replans" in caption, caption


def test_the_builtin_worlds_regenerate_from_the_repository_alone():
    import importlib.util

    import yaml

    spec = importlib.util.spec_from_file_location("make_builtin_worlds", ROOT / "scripts" / "make_builtin_worlds.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    data = ROOT / "src" / "m3p" / "world" / "data"
    assert mod.maze(ROOT / "scripts" / "data" / "edpl_maze.json") == yaml.safe_load((data / "maze.yaml").read_text())
    assert mod.four_rooms() == yaml.safe_load((data / "four_rooms.yaml").read_text())
    from m3p.world.generate import rooms_world, with_lidar

    lidar = yaml.safe_load((data / "lidar_rooms.yaml").read_text())
    assert lidar == {**with_lidar(rooms_world(2, 2, seed=0)), "name": "lidar-rooms"}


def test_the_readme_parameters_example_is_the_committed_config_and_is_accepted():
    from m3p.config import Config
    from m3p.config_file import read_overrides, with_overrides

    block = re.search(r"\*\*Parameters\.\*\*.*?```yaml\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    path = ROOT / "docs" / "configs" / "full-strength.yaml"
    body = "".join(line + "\n" for line in path.read_text().splitlines() if not line.startswith("#"))
    assert block == body
    cfg = with_overrides(Config(), read_overrides(path))
    assert cfg.tracker.likelihood_temper == 1.0 and cfg.planner.objective == "entropy_rate" and cfg.planner.local_motions


def test_every_committed_config_file_is_accepted_and_named_in_the_results():
    from m3p.config import Config
    from m3p.config_file import read_overrides, with_overrides

    results = (ROOT / "docs" / "results.md").read_text()
    files = sorted((ROOT / "docs" / "configs").glob("*.yaml"))
    assert len(files) >= 3
    for path in files:
        overrides = read_overrides(path)
        assert overrides and with_overrides(Config(), overrides) != Config(), path
        assert f"docs/configs/{path.name}" in results, f"{path.name} is not in docs/results.md"
