"""The docs: the reference pages are what the code generates, the site builds with warnings as errors and leads
to what a user looks for first, the quick start's runnable blocks run, and the version is one."""

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
GENERATOR = DOCS / "generate_reference.py"
# a block the quick-start test runs: this line, then a bash fence
RUNNABLE = re.compile(r"<!-- runnable -->\n```bash\n(.*?)```", re.S)


def test_the_parameter_and_cli_reference_pages_are_what_the_code_generates(capsys):
    spec = importlib.util.spec_from_file_location("generate_reference", GENERATOR)
    generator = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generator)
    assert generator.main(["--check"]) == 0, capsys.readouterr().err
    parameters = (DOCS / "reference/parameters.md").read_text()
    assert "| `image_transport` | string | `\"raw\"` |" in parameters and "## pose_gru" in parameters


def test_the_version_is_package_xmls_in_the_changelog_and_setup():
    version = re.search(r"<version>([^<]+)</version>", (ROOT / "package.xml").read_text()).group(1)
    top = re.search(r"^(\d+\.\d+\.\d+) \((\d{4}-\d\d-\d\d)\)\n-+$", (ROOT / "CHANGELOG.rst").read_text(), re.M)
    assert top and top.group(1) == version, "CHANGELOG.rst's newest entry is package.xml's version"
    assert 'Path("package.xml")' in (ROOT / "setup.py").read_text(), "setup.py reads it from package.xml"


def test_the_readme_is_about_one_screen():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 250, len(lines)
    assert any("docs/" in line for line in lines), "it points to the docs"


@pytest.mark.tools
def test_the_site_builds_with_warnings_as_errors_and_its_front_page_links_the_first_questions(tmp_path):
    run = subprocess.run([sys.executable, "-m", "sphinx", "-q", "-W", "--keep-going", "-b", "html", str(DOCS),
                          str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-4000:]
    front = (tmp_path / "index.html").read_text()
    for page in ("results.html", "reference/parameters.html", "bring-your-car.html"):   # Table 1, the nodes, a car
        assert f'href="{page}' in front, page
    assert "Table 1" in (tmp_path / "results.html").read_text()


@pytest.mark.graph
def test_the_topics_page_is_what_the_running_default_stack_shows(tiny_dataset):
    run = subprocess.run([sys.executable, str(GENERATOR), "--check", "--topics", str(tiny_dataset)],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]


def quick_start(folder: Path, tiny_dataset: Path) -> list[str]:
    """The quick start's runnable blocks, `folder` made a user's folder where they run: its data/synthtown-tiny is
    the suite's tiny town (made once per run; `dels3d synth` reuses it)."""
    (folder / "data").mkdir(exist_ok=True)
    if not (folder / "data/synthtown-tiny").exists():
        (folder / "data/synthtown-tiny").symlink_to(tiny_dataset)
    return RUNNABLE.findall((DOCS / "getting-started.md").read_text())


@pytest.mark.tools
def test_the_quick_starts_runnable_blocks_run_on_the_tiny_town_from_another_folder(tiny_dataset, tmp_path):
    blocks = quick_start(tmp_path, tiny_dataset)
    assert len(blocks) >= 3 and sum("dels3d demo " in b for b in blocks) == 1, "the quick start marks its blocks"
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    for block in blocks:
        if "dels3d demo " in block:
            continue            # test_end_to_end runs it, and checks what it records
        run = subprocess.run(["bash", "-e", "-c", block], cwd=tmp_path, env=env, capture_output=True, text=True,
                             timeout=300)
        assert run.returncode == 0, (block, run.stdout[-3000:], run.stderr[-3000:])
