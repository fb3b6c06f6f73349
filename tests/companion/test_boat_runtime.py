"""What runs on the boat (``companion/``, and the ``run`` command) never loads the
simulator, nor the desk tools."""

import ast
import subprocess
import sys
from pathlib import Path

COMPANION = Path(__file__).resolve().parents[2] / "companion"


def test_the_boats_run_command_loads_no_simulator_and_no_desk_tool():
    code = (
        "import sys\n"
        "from paddypilot.companion.desk import cli\n"
        "args = cli.build_parser('run').parse_args(['run', '--dry-run', '--source', '0'])\n"
        "import paddypilot.companion.build, paddypilot.companion.run\n"
        "import paddypilot.companion.link, paddypilot.companion.sources\n"
        "import paddypilot.companion.preview, paddypilot.companion.record\n"
        "loaded = sorted(m for m in sys.modules if m.startswith('paddypilot.'))\n"
        "print('\\n'.join(loaded))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert "paddypilot.companion.run" in out
    assert not [m for m in out if m.startswith("paddypilot.sim")], out
    desk = {m for m in out if m.startswith("paddypilot.companion.desk.")}
    assert desk <= {"paddypilot.companion.desk.cli", "paddypilot.companion.desk.run",
                    "paddypilot.companion.desk.common"}, desk


def test_no_module_of_the_boats_runtime_imports_the_simulator():
    for path in COMPANION.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            for name in names:
                assert not name.startswith(("paddypilot.sim", "paddypilot.companion.desk")), \
                    f"{path.name} imports {name}"
