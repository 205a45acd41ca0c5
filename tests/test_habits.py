"""The project's habits: a linter that passes, an API reference that builds from docstrings on
every public class and function, one version, a license, exports that list."""

import importlib
import inspect
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import m3p

ROOT = Path(__file__).resolve().parents[1]


def _tool(name):
    path = Path(sys.executable).parent / name
    found = str(path) if path.exists() else shutil.which(name)
    if not found:
        pytest.fail(f"{name} is not installed: `make test` installs it with the dev extra")
    return found


def test_ruff_finds_nothing():
    out = subprocess.run([_tool("ruff"), "check", "src", "tests", "scripts"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_api_reference_builds_with_warnings_as_errors(tmp_path):
    out = subprocess.run([_tool("mkdocs"), "build", "--strict", "--site-dir", str(tmp_path / "site")], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    page = (tmp_path / "site" / "robot" / "index.html").read_text()
    assert "LocalizationAgent" in page and "Global localization of one robot" in page


def _api_modules():
    pages = (ROOT / "docs" / "api").glob("*.md")
    return sorted({m for p in pages for m in re.findall(r"^::: ([\w.]+)$", p.read_text(), re.M)})


def test_every_public_class_and_function_of_the_reference_has_a_docstring():
    modules = _api_modules()
    assert "m3p.agent" in modules and len(modules) > 25
    missing = []
    for name in modules:
        mod = importlib.import_module(name)
        missing += [] if mod.__doc__ else [name]
        for n, obj in vars(mod).items():
            if n.startswith("_") or getattr(obj, "__module__", None) != name:
                continue
            if inspect.isclass(obj) or inspect.isfunction(obj):
                missing += [] if obj.__doc__ else [f"{name}.{n}"]
            if inspect.isclass(obj):
                for mn, m in vars(obj).items():
                    fn = m.fget if isinstance(m, property) else m
                    if not mn.startswith("_") and inspect.isfunction(fn) and not fn.__doc__:
                        missing.append(f"{name}.{n}.{mn}")
    assert not missing, missing


def test_the_version_is_written_once_and_the_license_is_there():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert m3p.__version__.count(".") == 2
    assert "BSD 3-Clause" in (ROOT / "LICENSE").read_text() and project["license"] == "BSD-3-Clause"


def test_dir_lists_the_exports_and_each_resolves():
    for name in m3p.__all__:
        assert name in dir(m3p)
        assert getattr(m3p, name) is not None
