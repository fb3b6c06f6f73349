"""The built wheel installs one top-level package, ``paddypilot``, and every module in it
imports from the wheel alone (no module still reaches for a top-level ``vision`` etc.)."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # builds the wheel


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # A copy of the tree, so that setuptools' build/ never lands (and goes stale) in it.
    src = out / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "out", "runs", "*.egg-info", "__pycache__", ".*_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(out), str(src)], check=True, cwd=out,
                   capture_output=True)
    (path,) = out.glob("paddypilot-*.whl")
    return path


def test_the_wheel_holds_paddypilot_alone(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/", 1)[0] for n in names}
    assert {t for t in top if not t.endswith(".dist-info")} == {"paddypilot"}, top
    for sub in ("vision", "guidance", "companion", "sim"):
        assert f"paddypilot/{sub}/__init__.py" in names
    assert "paddypilot/__main__.py" in names
    assert not any("/_root/" in n or "tests/" in n for n in names)


def test_every_module_of_the_wheel_imports_from_the_wheel(wheel, tmp_path):
    zipfile.ZipFile(wheel).extractall(tmp_path / "site")
    code = (
        "import importlib, pkgutil, sys, paddypilot\n"
        "site = sys.argv[1]\n"
        "for m in pkgutil.walk_packages(paddypilot.__path__, 'paddypilot.'):\n"
        "    if m.name.endswith('__main__'):\n"
        "        continue\n"
        "    mod = importlib.import_module(m.name)\n"
        "    assert mod.__file__.startswith(site), (m.name, mod.__file__)\n"
        "for name in ('vision', 'guidance', 'companion', 'sim'):\n"
        "    assert name not in sys.modules, name\n"
    )
    site = str(tmp_path / "site")
    env = {"PYTHONPATH": site, "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, "-c", code, site], cwd=tmp_path, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "paddypilot", "--help"], cwd=tmp_path, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0 and "usage: paddypilot" in r.stdout, r.stderr
