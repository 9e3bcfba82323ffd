"""capjax/_quiet_mjx.py: the subpackages that use MJX import it without a line of output."""

import subprocess
import sys


def test_importing_the_mjx_subpackages_prints_nothing():
  r = subprocess.run([sys.executable, "-c", "import capjax.mjx, capjax.balance, capjax.rl"], capture_output=True,
                     text=True, timeout=600)
  assert r.returncode == 0, r.stderr
  assert r.stdout == "" and r.stderr == "", (r.stdout, r.stderr)


def test_other_output_of_that_import_passes_through(capsys):
  # Only Warp's two lines are dropped: anything else printed on that import is still heard.
  from capjax._quiet_mjx import _quietly

  def noisy():
    print("Failed to import warp: No module named 'warp'")
    print("something else")
    print("Failed to import mujoco_warp: No module named 'warp'")

  _quietly(noisy)
  assert capsys.readouterr().out == "something else\n"
