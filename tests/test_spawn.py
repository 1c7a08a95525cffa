"""fgquad.spawn: a "spawn" child started inside main_module_hidden does not re-run the parent's script."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = """
import multiprocessing as mp
import sys
from fgquad.spawn import main_module_hidden
print("script ran", flush=True)   # no __main__ guard: a child that re-ran the script would print it again
with main_module_hidden():
    child = mp.get_context("spawn").Process(target=print, args=("child ran",))
    child.start()
    child.join()
print("file restored", "__file__" in sys.modules["__main__"].__dict__, flush=True)
"""


def test_a_spawned_child_does_not_rerun_a_script_without_a_main_guard(tmp_path):
    script = tmp_path / "no_guard.py"
    script.write_text(SCRIPT)
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, check=True).stdout
    assert out.count("script ran") == 1, out
    assert "child ran" in out and "file restored True" in out, out
