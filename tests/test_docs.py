"""The documentation stays in step with the code."""

import re
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _first_block(text: str, heading: str) -> str:
    m = re.search(rf"^#+\s*{heading}.*?$(.*)", text, re.I | re.M | re.S)
    assert m, heading
    block = re.search(r"```[a-zA-Z]*\n(.*?)```", m.group(1), re.S)
    assert block, heading
    return block.group(1)


def test_generated_pages_are_current():
    gen = runpy.run_path(str(ROOT / "docs" / "gen_config.py"))
    assert gen["main"](["--check"]) == 0, "run: python docs/gen_config.py"


def test_config_reference_lists_every_field():
    import dataclasses

    from oet_gym.config import OETConfig

    page = (ROOT / "docs" / "config.md").read_text(encoding="utf-8")
    for field in dataclasses.fields(OETConfig):
        assert f"| `{field.name}` |" in page, field.name


def test_getting_started_has_the_readme_quick_start():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    index = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    assert _first_block(readme, "quick start") == _first_block(index, "install and run")


def test_every_page_in_the_nav_exists():
    nav = re.findall(r":\s*([\w/.-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), re.M)
    assert nav
    for page in nav:
        assert (ROOT / "docs" / page).exists(), page


@pytest.mark.skipif(shutil.which("mkdocs") is None, reason="mkdocs not installed (extra [docs])")
def test_mkdocs_build_strict(tmp_path):
    proc = subprocess.run(
        [shutil.which("mkdocs") or "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": str(Path(sys.executable).parent)},
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "index.html").exists()
