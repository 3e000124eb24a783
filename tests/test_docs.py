"""The documentation site builds (mkdocs --strict: no broken links, every API docstring parses),
and the config reference page is the schema's own output."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from jaxdem import config

ROOT = Path(__file__).parents[1]


def test_config_reference_page_matches_the_schema():
    assert (ROOT / "docs" / "configs.md").read_text() == config.reference() + "\n", \
        "docs/configs.md is stale: regenerate it with  python -c \"from jaxdem import config; print(config.reference())\" > docs/configs.md"


def test_documentation_site_builds_strictly(tmp_path):
    if shutil.which("mkdocs") is None and not (Path(sys.executable).parent / "mkdocs").exists():
        pytest.fail("mkdocs is part of the test extra: pip install '.[test]'")
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")], cwd=ROOT,
                         capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "index.html").read_text().count("jaxdem.config.build") >= 1
