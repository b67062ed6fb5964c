"""The curated public API: every name resolves, the README's Library example runs as
written, importing stays light, and library figures leave matplotlib's global state alone."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import fieldsense

ROOT = Path(__file__).resolve().parents[1]


def test_every_public_name_resolves_and_is_documented() -> None:
    # __all__ is exactly the lazily loaded table plus the version.
    assert sorted(fieldsense.__all__) == sorted(fieldsense._WHERE)
    for name in fieldsense.__all__:
        value = getattr(fieldsense, name)
        if name != "__version__":
            assert value.__doc__, f"fieldsense.{name} has no docstring"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = fieldsense.nope


def test_readme_library_example_runs_as_written() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Library") :]
    code = re.search(r"```python\n(.*?)```", section, re.S)
    assert code is not None
    block = code.group(1)
    # The example uses only the public names: no submodule of fieldsense is imported.
    assert not re.search(r"from fieldsense[.\w]* import|import fieldsense\.", block)
    run = subprocess.run(
        [sys.executable, "-c", block], capture_output=True, text=True, timeout=600, check=False
    )
    assert run.returncode == 0, run.stderr
    assert "RMSE" in run.stdout


def test_import_is_light() -> None:
    """``import fieldsense`` loads neither numpy nor scipy; names load on first use."""
    code = "import sys, fieldsense; print('numpy' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


BACKEND_SCRIPT = r"""
import matplotlib
matplotlib.use("svg")
import matplotlib.pyplot as plt
import numpy as np
from pathlib import Path
from fieldsense.geometry.area import Area
from fieldsense.study.plots import rmse_figure, trajectories_figure
out = Path(sys.argv[1])
steps = np.arange(5.0)
rmse_figure(out / "a.png", [0], ["grid"], steps, np.ones((1, 1, 3, 5)))
area = Area((4.0, 4.0), 0.5)
trajectories_figure(out / "b.png", area, np.ones(area.shape), np.zeros((0, 3)),
                    {"grid": np.zeros((3, 3))}, 0)
print(matplotlib.get_backend(), len(plt.get_fignums()))
"""


def test_library_figures_leave_the_backend_and_pyplot_alone(tmp_path: Path) -> None:
    """A notebook user's backend ("svg" here) and pyplot's figure list stay as they were."""
    script = "import sys\n" + BACKEND_SCRIPT
    out = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["svg", "0"]
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"


def test_python_dash_m_is_the_command() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "fieldsense", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0
    assert out.stdout.strip() == f"fieldsense {fieldsense.__version__}"


def _documented_modules() -> set[str]:
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    table = text[text.index("| module | one concept |") :].split("\n\n")[0]
    names: set[str] = set()
    for row in table.splitlines()[2:]:
        names.update(re.findall(r"`([\w/]+)`", row.split("|")[1]))
    return names


def test_design_module_table_matches_the_tree() -> None:
    """docs/design.md lists every module of the package, and only those."""
    src = ROOT / "src" / "fieldsense"
    modules = {
        str(p.relative_to(src).with_suffix(""))
        for p in src.rglob("*.py")
        if p.name != "__init__.py"
    }
    assert _documented_modules() == modules
