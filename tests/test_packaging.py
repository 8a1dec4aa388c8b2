"""``pip install .`` (not only editable) must carry the airframes with the package, and say
the version the code (and so every log it writes) says."""

from __future__ import annotations

import email.parser
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import REPO, run_cli
from formation import __version__

# The copy the wheel is built from carries another version than the tree: the wheel must take
# it from formation.__version__, not from a second copy of the number in pyproject.toml.
BUILT_VERSION = __version__ + ".post999"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    tmp_path = tmp_path_factory.mktemp("wheel")
    # Build from a copy of the tracked files: setuptools keeps a build/ folder in the source
    # tree, and a stale one would hide a package missing from pyproject's list.
    src = tmp_path / "src"
    for p in tracked_files("."):
        if (REPO / p).is_file():
            (src / p).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / p, src / p)
    init = src / "formation" / "__init__.py"
    text, n = re.subn(r'^__version__ = "[^"]*"$', f'__version__ = "{BUILT_VERSION}"',
                      init.read_text(), flags=re.M)
    assert n == 1, "formation/__init__.py has no plain __version__ line"
    init.write_text(text)
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps",
                    "-q", "-w", str(tmp_path)], check=True, capture_output=True, timeout=300)
    return zipfile.ZipFile(next(tmp_path.glob("formation-*.whl")))


def test_wheel_contains_every_airframe_file(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    tracked = tracked_files("aircraft")
    wanted = [p for p in tracked if p.endswith((".xml", ".yaml", ".md"))]
    assert wanted, "no airframe files tracked"
    for p in wanted:
        assert "formation_aircraft/" + p[len("aircraft/"):] in names, p
    sources = [p for p in tracked_files("formation") if p.endswith(".py")]
    missing = [p for p in sources if p not in names]
    assert not missing, f"modules left out of the wheel (pyproject packages list): {missing}"


def test_wheel_version_is_the_one_the_code_records(wheel: zipfile.ZipFile) -> None:
    meta_name = next(n for n in wheel.namelist() if n.endswith(".dist-info/METADATA"))
    meta = email.parser.Parser().parsestr(wheel.read(meta_name).decode())
    assert meta["Version"] == BUILT_VERSION


def test_wheel_carries_the_licence_its_metadata_names(wheel: zipfile.ZipFile) -> None:
    # pyproject says MIT; a wheel without the text gives a user nothing to cite or comply with
    meta_name = next(n for n in wheel.namelist() if n.endswith(".dist-info/METADATA"))
    meta = email.parser.Parser().parsestr(wheel.read(meta_name).decode())
    assert meta["License-Expression"] == "MIT"
    texts = [n for n in wheel.namelist() if n.endswith(".dist-info/licenses/LICENSE")]
    assert texts, "no LICENSE in the wheel"
    assert wheel.read(texts[0]).decode().startswith("MIT License")


def test_version_option_prints_the_version_logs_record(tmp_path: Path) -> None:
    done = run_cli(["--version"], cwd=tmp_path)
    assert (done.returncode, done.stdout, done.stderr) == (0, f"formation {__version__}\n", "")


def tracked_files(folder: str) -> list[str]:
    return subprocess.run(["git", "ls-files", folder], cwd=REPO, capture_output=True, text=True,
                          check=True).stdout.split()
