"""Packaging: one version string (lfdo_env.__version__, which pyproject.toml reads), the
citation metadata that repeats it, and the PEP 561 marker that ships with the package."""

import re
from importlib import metadata, resources
from pathlib import Path

import lfdo_env

ROOT = Path(__file__).resolve().parents[1]


def test_version_is_the_installed_distributions():
    assert lfdo_env.__version__ == metadata.version("lfdo_env")


def test_pyproject_reads_the_version_from_the_package():
    text = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^dynamic = \["version"\]', text, re.M)
    assert re.search(r'^version = \{ attr = "lfdo_env.__version__" \}', text, re.M)
    assert not re.search(r'^version = "', text, re.M)


def test_citation_and_readme_cite_the_package_version():
    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(r'^version: "(.*)"', cff, re.M).group(1) == lfdo_env.__version__
    bib = re.search(r"version = \{(.*)\}", (ROOT / "README.md").read_text()).group(1)
    assert bib == lfdo_env.__version__


def test_py_typed_marker_ships():
    assert resources.files("lfdo_env").joinpath("py.typed").is_file()
    text = (ROOT / "pyproject.toml").read_text()
    package_data = text.split("[tool.setuptools.package-data]", 1)[1].split("\n[", 1)[0]
    assert re.search(r'^"lfdo_env" = \["py.typed"\]', package_data, re.M)
