"""The package layering DESIGN.md asks for: the shared types and the rig pull in nothing above them."""

from __future__ import annotations

import subprocess
import sys

from litmap_cli import ROOT

PROJECT = ("calib", "recorder", "replay", "fusion", "mapping")


def _loaded_after(statement: str) -> set[str]:
    code = (f"import sys\n{statement}\n"
            f"print('\\n'.join(m for m in sys.modules if m.split('.')[0] in {PROJECT!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    return set(out.stdout.split())


def test_types_import_nothing_of_the_project() -> None:
    assert _loaded_after("import calib.types") == {"calib", "calib.types"}


def test_calib_imports_no_other_package() -> None:
    loaded = _loaded_after("import calib.rig, calib.camera, calib.chart, calib.lidar_models, calib.types")
    assert {m.split(".")[0] for m in loaded} == {"calib"}, loaded
